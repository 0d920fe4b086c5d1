#!/bin/bash
# The deep-RL baselines' runs of issue 18 (docs/rl.md, paper/results/rl/README.md), from a clean checkout with .venv
# set up (bash .ci/setup). Long: days of CPU in all. Every step resumes where it stopped (rl train from its last
# checkpoint, evaluate from its episode rows), so rerunning the script continues the whole set; runs that are
# done are skipped in seconds. JOBS runs go side by side (default 1; one core each).
#
#   bash paper/rl_runs.sh                 # every run, in order: the ring's seed 0, the velocity regression, the
#                                         # dungeon, the ring's seeds 1-2
#   ONLY=ring-seed0 bash paper/rl_runs.sh # one part: ring-seed0, vreg, dungeon, ring-seeds12
#   bash paper/rl_runs.sh one TASK ALGO PARAM REGIME SEED STEPS   # one run (what the parts call)
#   bash paper/rl_runs.sh vreg TASK SEED STEPS                    # one velocity regression (the vreg part's)
#
# Budgets (the issue's): PPO and TRPO 1M environment steps, SAC 200k at its default update ratio (one gradient
# step per environment step). Each run keeps its model at the snapshot steps; every snapshot is evaluated on the
# validation scenes (train split, seed 99, 10 x 2, as the learner's) for the learning curve, and the final model
# on the held-out scenes of paper/results/exp1 (test-id and test-ood, seed 0, 20 x 5) or the 200 dungeon test maps.
set -euo pipefail
export OMP_NUM_THREADS=1
R=${RUNS:-runs/rl}
OCP=.venv/bin/ocp-snam
MAPS=${MAPS:-../shared/data/dungeon_maps}

snapshots() {   # the snapshot steps of a budget
  case $1 in
    1000000) echo 10000,30000,100000,300000,1000000 ;;
    200000) echo 10000,30000,100000,200000 ;;
    *) echo "$1" ;;
  esac
}

one() {
  local task=$1 algo=$2 param=$3 regime=$4 seed=$5 steps=$6
  local out="$R/$task/$regime/$algo-$param/seed$seed" method="$algo-$param" snaps
  snaps=$(snapshots "$steps")
  if [ "$task" = ring ]; then
    $OCP rl train --task ring --algo "$algo" --param "$param" --regime "$regime" --scenes "$R/scenes" \
        --steps "$steps" --seed "$seed" --snapshots "$snaps" --checkpoint-every 20000 --out "$out"
    for k in ${snaps//,/ }; do
      $OCP evaluate --split train --n 10 --pairs 2 --seed 99 --methods "$method" --workers 1 \
          --checkpoint "$out/snapshots/model_$k.zip" --out "$out/val/$k" > /dev/null
    done
    for sp in test-id test-ood; do
      $OCP evaluate --split "$sp" --n 20 --pairs 5 --methods "$method" --workers 1 --checkpoint "$out" \
          --out "$out/eval/$sp" > /dev/null
    done
  else
    $OCP rl train --task dungeon --algo "$algo" --param "$param" --regime "$regime" --maps "$MAPS/train" \
        --steps "$steps" --seed "$seed" --snapshots "$snaps" --checkpoint-every 20000 --out "$out"
    for k in ${snaps//,/ }; do
      $OCP evaluate --task dungeon --maps "$R/val_maps" --methods "$method" --workers 1 \
          --checkpoint "$out/snapshots/model_$k.zip" --out "$out/val/$k" > /dev/null
    done
    $OCP evaluate --task dungeon --maps "$MAPS/test" --methods "$method" --workers 1 --checkpoint "$out" \
        --out "$out/eval/test" > /dev/null
  fi
  echo "done: $out"
}

vreg() {   # the velocity regression (learners.rl.regression) on the task's references, then its evaluations
  local task=$1 seed=$2 steps=$3 snaps=100,300,1000,3000,$3
  local out="$R/$task/stagewise/vreg-kin/seed$seed" src
  if [ "$task" = ring ]; then
    [ -f "$R/refs.h5" ] || $OCP references generate --scenes "$R/scenes" --out "$R/refs.h5" --workers 1 > /dev/null
    $OCP rl regress --task ring --refs "$R/refs.h5" --scenes "$R/scenes" --steps "$steps" --seed "$seed" \
        --snapshots "$snaps" --set learner.val_every=100 --set learner.checkpoint_every=500 --out "$out"
    for k in ${snaps//,/ }; do
      $OCP evaluate --split train --n 10 --pairs 2 --seed 99 --methods vreg-kin --workers 1 \
          --checkpoint "$out/snapshots/model_$k.zip" --out "$out/val/$k" > /dev/null
    done
    for sp in test-id test-ood; do
      $OCP evaluate --split "$sp" --n 20 --pairs 5 --methods vreg-kin --workers 1 --checkpoint "$out" \
          --out "$out/eval/$sp" > /dev/null
    done
  else
    # the dungeon's stage references (paper/dungeon_runs.sh makes the same ones)
    src=runs/dungeon_refs.h5
    [ -f "$src" ] || { mkdir -p runs/dungeon_train200
      for k in $(seq 1 200); do ln -sf "$(realpath "$MAPS/train/$k.png")" "runs/dungeon_train200/$k.png"; done
      [ -d runs/dungeon_stages ] || $OCP scenes dungeon --maps runs/dungeon_train200 --per-map 4 --seed 0 \
          --out runs/dungeon_stages
      $OCP references generate --scenes runs/dungeon_stages --out "$src" --workers 1 --set references.C=32 \
          --set references.per_scene=2 > /dev/null; }
    $OCP rl regress --task dungeon --refs "$src" --maps "$MAPS/train" --steps "$steps" --seed "$seed" \
        --snapshots "$snaps" --set learner.val_every=100 --set learner.checkpoint_every=500 --out "$out"
    for k in ${snaps//,/ }; do
      $OCP evaluate --task dungeon --maps "$R/val_maps" --methods vreg-kin --workers 1 \
          --checkpoint "$out/snapshots/model_$k.zip" --out "$out/val/$k" > /dev/null
    done
    $OCP evaluate --task dungeon --maps "$MAPS/test" --methods vreg-kin --workers 1 --checkpoint "$out" \
        --out "$out/eval/test" > /dev/null
  fi
  echo "done: $out"
}

budget() { if [ "$1" = sac ]; then echo 200000; else echo 1000000; fi; }

part() {   # the runs of one part, one per line: TASK ALGO PARAM REGIME SEED STEPS
  case $1 in
    ring-seed0|ring-seeds12)
      local seeds=0
      [ "$1" = ring-seeds12 ] && seeds="1 2"
      for seed in $seeds; do for algo in ppo sac trpo; do for param in kin coef dyn; do
        echo ring $algo $param stagewise $seed "$(budget $algo)"
      done; done; done ;;
    vreg)
      for seed in 0 1 2; do echo vreg ring $seed 5000; done
      echo vreg dungeon 0 5000 ;;
    dungeon)
      for regime in stagewise full; do for algo in ppo sac trpo; do
        echo dungeon $algo kin $regime 0 "$(budget $algo)"
      done; done ;;
  esac
}

prepare() {   # the ring's train scenes (the learner's: train split, seed 1, 200 x 1), 20 validation maps (train 1-20)
  mkdir -p "$R" "$R/val_maps"
  [ -f "$R/scenes/train_env0199_pair00.json" ] ||
    $OCP scenes generate --split train --n 200 --pairs 1 --seed 1 --out "$R/scenes" > /dev/null
  for i in $(seq 1 20); do ln -sf "$(realpath "$MAPS/train/$i.png")" "$R/val_maps/$i.png"; done
}

prepare
if [ "${1:-}" = one ] || [ "${1:-}" = vreg ]; then
  cmd=$1
  shift
  "$cmd" "$@"
  exit 0
fi

for p in ${ONLY:-ring-seed0 vreg dungeon ring-seeds12}; do
  if [ "$p" = vreg ]; then
    part "$p" | xargs -P "${JOBS:-1}" -L 1 bash "$0"
  else
    part "$p" | xargs -P "${JOBS:-1}" -L 1 bash "$0" one
  fi
done

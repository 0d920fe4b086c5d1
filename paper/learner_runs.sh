#!/bin/bash
# The learner's runs of issue 20 (paper/results/learner/README.md), from a clean checkout with .venv set up.
# Long: about 2 hours on a 2-core CPU. Each step resumes where it stopped (train and evaluate both resume).
# Part 1 (2026-12-21) is the default loss with the prior term; part 2 (2026-12-20) the runs before it, whose
# loss settings are now given explicitly (w_prior 0, the NNLS damping target).
set -euo pipefail
export OMP_NUM_THREADS=1
R=${RUNS:-runs/learner}
mkdir -p "$R"
O="--set learner.batch=32 --set learner.val_every=100 --set learner.checkpoint_every=100 --set learner.val_max=256"
ANCHOR="--set learner.beta_floor=0.5 --set learner.lam_floor=5 --set learner.alpha_floor=5 --set learner.mu_floor=2"
.venv/bin/ocp-snam scenes generate --split train --n 200 --pairs 1 --seed 1 --out "$R/scenes"
.venv/bin/ocp-snam references generate --scenes "$R/scenes" --out "$R/refs.h5" --workers 1

# ---- part 1 (2026-12-21): the default loss (w_prior 1, u_sigma 0.5 N, damping towards the nominal mu)
# model selection on the validation scenes (train split, seed 99, 10 x 2), never on test-id / test-ood
for wp in 0.1 0.3 1; do
  .venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w$wp" --steps 400 --seed 0 $O --set learner.w_prior=$wp
  .venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
      --checkpoint "$R/prior/w$wp" --workers 2 --out "$R/val/prior_w$wp"
done
# the same without the port force's entry in the prior (u_sigma huge; these ran before u_sigma existed, when the
# prior had no port entry) and without a port (u_max 0)
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_free_port" --steps 400 --seed 0 $O \
    --set learner.u_sigma=1e9
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w0.1_free_port" --steps 400 --seed 0 $O \
    --set learner.u_sigma=1e9 --set learner.w_prior=0.1
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_no_port" --steps 400 --seed 0 $O --set learner.u_max=0
for r in w1_free_port w0.1_free_port w1_no_port; do
  .venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
      --checkpoint "$R/prior/$r" --workers 2 --out "$R/val/prior_$r"
done
# bending and squeeze windows counted 3 times; the default for 1200 steps; the default with test-time head adaptation
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_1200" --steps 1200 --seed 0 $O
.venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
    --checkpoint "$R/prior/w1_1200" --workers 2 --out "$R/val/prior_w1_1200"
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_event2" --steps 400 --seed 0 $O --set learner.w_event=2
.venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
    --checkpoint "$R/prior/w1_event2" --workers 2 --out "$R/val/prior_w1_event2"
.venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam --checkpoint "$R/prior/w1" \
    --set online.head_adapt=true --workers 2 --out "$R/val/prior_w1_head"
# the default trained on surrogate-generated targets (the fixed weights' rollouts from the references' starts)
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_surrogate" --steps 400 --seed 0 $O \
    --set learner.targets=surrogate
.venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
    --checkpoint "$R/prior/w1_surrogate" --workers 2 --out "$R/val/prior_w1_surrogate"
.venv/bin/python paper/learner_targets.py --refs "$R/refs.h5" --max 256 --checkpoint "w_prior 1 (default)=$R/prior/w1" \
    "surrogate targets=$R/prior/w1_surrogate" --out paper/results/learner/targets_surrogate.md
# held-out navigation with the selected navigator (w_prior 1)
for sp in test-id test-ood; do
  .venv/bin/ocp-snam evaluate --split $sp --n 20 --pairs 5 --methods grl-snam --checkpoint "$R/prior/w1" \
      --workers 2 --out "$R/eval/prior/$sp"
done
.venv/bin/python paper/learner_table.py --learned "$R/eval/prior/test-id" "$R/eval/prior/test-ood" \
    --out paper/results/learner/heldout.md
# training seeds 1 and 2 of the default, every one reported (no selection among them)
for sd in 1 2; do
  .venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/w1_seed$sd" --steps 400 --seed $sd $O
  .venv/bin/ocp-snam evaluate --split train --n 10 --pairs 2 --seed 99 --methods grl-snam \
      --checkpoint "$R/prior/w1_seed$sd" --workers 2 --out "$R/val/prior_w1_seed$sd"
  for sp in test-id test-ood; do
    .venv/bin/ocp-snam evaluate --split $sp --n 20 --pairs 5 --methods grl-snam --checkpoint "$R/prior/w1_seed$sd" \
        --workers 2 --out "$R/eval/prior_seed$sd/$sp"
  done
  .venv/bin/python paper/learner_table.py --learned "$R/eval/prior_seed$sd/test-id" "$R/eval/prior_seed$sd/test-ood" \
      --out paper/results/learner/heldout_seed$sd.md
done
# the ablation under the default loss; the cell (0.1, 0.5) is prior/w1
for cell in "0 0" "0 0.5" "0.1 0"; do
  set -- $cell
  .venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/prior/ablation/fric$1_multi$2" --steps 400 --seed 0 $O \
      --set learner.w_fric=$1 --set learner.w_multi=$2
  .venv/bin/ocp-snam evaluate --split test-id --n 4 --pairs 5 --methods grl-snam \
      --checkpoint "$R/prior/ablation/fric$1_multi$2" --workers 2 --out "$R/eval/abl_prior/fric$1_multi$2"
done
.venv/bin/ocp-snam evaluate --split test-id --n 4 --pairs 5 --methods grl-snam --checkpoint "$R/prior/w1" \
    --workers 2 --out "$R/eval/abl_prior/fric0.1_multi0.5"
.venv/bin/python paper/learner_curve.py --run "$R/prior/w1" --n 10 --pairs 2 --seed 99 --workers 2 \
    --out paper/results/learner/curve --cache "$R/curve_prior"
.venv/bin/python paper/learner_targets.py --refs "$R/refs.h5" --max 256 --checkpoint "w_prior 1 (default)=$R/prior/w1" \
    "w_prior 0.3=$R/prior/w0.3" "w_prior 0.1=$R/prior/w0.1" "w_prior 1, port free=$R/prior/w1_free_port" \
    "w_prior 1, no port=$R/prior/w1_no_port" "default, w_fric 0, w_multi 0=$R/prior/ablation/fric0_multi0" \
    "default, w_fric 0, w_multi 0.5=$R/prior/ablation/fric0_multi0.5" \
    "default, w_fric 0.1, w_multi 0=$R/prior/ablation/fric0.1_multi0" --out paper/results/learner/targets_prior.md
.venv/bin/python paper/learner_figures.py --checkpoint "$R/prior/w1" --out paper/results/learner
.venv/bin/python paper/learner_identifiability.py --steps 600 --seeds 0 1 2 --out paper/results/learner
.venv/bin/python -m paper.learner_barrier_convergence

# test-time head adaptation on the held-out scenes, beside the same navigator without it (2026-12-25; the
# results README's regen_2026-12-25: prior/w1 as regenerated by the commands above)
for sp in test-id test-ood; do
  .venv/bin/ocp-snam evaluate --split $sp --n 20 --pairs 5 --methods grl-snam --checkpoint "$R/prior/w1" \
      --set online.head_adapt=true --workers 2 --out "$R/eval/head/$sp"
done
.venv/bin/python paper/learner_table.py --learned "$R/eval/head/test-id" "$R/eval/head/test-ood" \
    --out paper/results/learner/regen_2026-12-25/heldout_head.md

# ---- part 2 (2026-12-20): before the prior term
O="$O --set learner.w_prior=0 --set learner.mu_ref=nnls"
# the paper's loss, floors 0.1 (the defaults)
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/paper_loss" --steps 2000 --seed 0 $O
# floors at half the fixed weights
.venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/anchored" --steps 1000 --seed 0 $O $ANCHOR
# the ablation (w_fric, w_multi); the cell (0.1, 0.5) is the paper-loss run's step-400 snapshot
for cell in "0 0" "0 0.5" "0.1 0"; do
  set -- $cell
  .venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$R/abl/fric$1_multi$2" --steps 400 --seed 0 $O \
      --set learner.w_fric=$1 --set learner.w_multi=$2
done
# the ablation's navigation (test-id environments 0-3 x 5 pairs); the (0.1, 0.5) cell is paper_loss at step 400
for c in "paper400 $R/paper_loss/snapshots/step_000400.pt" "fric0_multi0 $R/abl/fric0_multi0" \
         "fric0_multi0.5 $R/abl/fric0_multi0.5" "fric0.1_multi0 $R/abl/fric0.1_multi0"; do
  set -- $c
  .venv/bin/ocp-snam evaluate --split test-id --n 4 --pairs 5 --methods grl-snam --checkpoint $2 --workers 2 \
      --out "$R/eval/abl/$1"
done
# what the targets are, on held-out references
.venv/bin/python paper/learner_targets.py --refs "$R/refs.h5" --max 256 --checkpoint "paper loss=$R/paper_loss" \
    "anchored=$R/anchored" "w_fric 0, w_multi 0=$R/abl/fric0_multi0" "w_fric 0, w_multi 0.5=$R/abl/fric0_multi0.5" \
    --out paper/results/learner/targets.md
# held-out navigation (the exp1 scenes) with the best ablation cell, its learning curve and the figures
N="$R/abl/fric0_multi0.5"
for sp in test-id test-ood; do
  .venv/bin/ocp-snam evaluate --split $sp --n 20 --pairs 5 --methods grl-snam --checkpoint "$N" \
      --workers 2 --out "$R/eval/nofric/$sp"
done
.venv/bin/python paper/learner_table.py --learned "$R/eval/nofric/test-id" "$R/eval/nofric/test-ood" \
    --out paper/results/learner/before_prior/heldout.md
.venv/bin/python paper/learner_curve.py --run "$N" --n 10 --pairs 2 --seed 99 --workers 2 \
    --out paper/results/learner/before_prior/curve --cache "$R/curve"
.venv/bin/python paper/learner_figures.py --checkpoint "$N" --out paper/results/learner/before_prior

# ---- 2026-12-25: the query rule (online.policy_query), three training seeds under both rules
# (paper/results/learner/policy_query/README.md; seed 0 is prior/w1, its step-rule rows regen_2026-12-25/nohead).
# The sense rule runs the default NumPy inference (seedS_sense_numpy.md); the torch-inference tables seedS_sense.md
# were made by this block at commit 6c16db8, before the NumPy inference existed.
for sd in 0 1 2; do
  ck="$R/prior/w1"; [ $sd = 0 ] || ck="$R/prior/w1_seed$sd"
  [ $sd = 0 ] || .venv/bin/ocp-snam train --refs "$R/refs.h5" --out "$ck" --steps 400 --seed $sd $O
  for rule in step sense; do
    for sp in test-id test-ood; do
      .venv/bin/ocp-snam evaluate --split $sp --n 20 --pairs 5 --methods grl-snam --checkpoint "$ck" \
          --set online.policy_query=$rule --workers 2 --out "$R/eval/query_${rule}_seed$sd/$sp"
    done
    .venv/bin/python paper/learner_table.py --learned "$R/eval/query_${rule}_seed$sd/test-id" \
        "$R/eval/query_${rule}_seed$sd/test-ood" \
        --out paper/results/learner/policy_query/seed${sd}_$( [ $rule = sense ] && echo sense_numpy || echo step ).md
  done
done

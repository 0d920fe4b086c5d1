#!/bin/bash
# The learner's runs of issue 20 (paper/results/learner/README.md), from a clean checkout with .venv set up.
# Long: about 2 hours on a 2-core CPU. Each step resumes where it stopped (train and evaluate both resume).
set -euo pipefail
export OMP_NUM_THREADS=1
R=${RUNS:-runs/learner}
mkdir -p "$R"
O="--set learner.batch=32 --set learner.val_every=100 --set learner.checkpoint_every=100 --set learner.val_max=256"
ANCHOR="--set learner.beta_floor=0.5 --set learner.lam_floor=5 --set learner.alpha_floor=5 --set learner.mu_floor=2"
.venv/bin/ocp-snam scenes generate --split train --n 200 --pairs 1 --seed 1 --out "$R/scenes"
.venv/bin/ocp-snam references generate --scenes "$R/scenes" --out "$R/refs.h5" --workers 1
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
    --out paper/results/learner/heldout.md
.venv/bin/python paper/learner_curve.py --run "$N" --n 10 --pairs 2 --seed 99 --workers 2 \
    --out paper/results/learner/curve --cache "$R/curve"
.venv/bin/python paper/learner_figures.py --checkpoint "$N" --out paper/results/learner

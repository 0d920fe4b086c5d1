#!/usr/bin/env bash
# The dungeon task's runs (issue 16; docs/dungeon.md), each resumable or quick, in order:
#   1. every non-learned method on the 200 test maps, with fig:dungeon_map on test map 72;
#   2. stage scenes cut from train maps 1-200 and their references (the stage OCP on the extracted circles);
#   3. a navigator trained on them, then GRL-SNAM driven by it on the 200 test maps.
# Tuning used train maps only. Outputs: paper/results/dungeon, paper/results/dungeon_learned, runs/dungeon_*.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OCP=.venv/bin/ocp-snam
DATA=../shared/data/dungeon_maps
W=${WORKERS:-2}
$OCP evaluate --task dungeon --maps $DATA/test --methods grl-snam,astar-grid,pf,cbf,dwa --figure-map 72.png \
    --out paper/results/dungeon --workers "$W"
mkdir -p runs/dungeon_train200
for k in $(seq 1 200); do ln -sf "$(realpath $DATA/train/$k.png)" runs/dungeon_train200/$k.png; done
[ -d runs/dungeon_stages ] || $OCP scenes dungeon --maps runs/dungeon_train200 --per-map 4 --seed 0 --out runs/dungeon_stages
[ -f runs/dungeon_refs.h5 ] || $OCP references generate --scenes runs/dungeon_stages --out runs/dungeon_refs.h5 \
    --workers "$W" --set references.C=32 --set references.per_scene=2
$OCP train --refs runs/dungeon_refs.h5 --out runs/dungeon_nav --steps 400 --seed 0
$OCP evaluate --task dungeon --maps $DATA/test --methods grl-snam --checkpoint runs/dungeon_nav --figure-map 72.png \
    --out paper/results/dungeon_learned --workers "$W"
cp runs/dungeon_nav/metrics.csv runs/dungeon_nav/curves.png paper/results/dungeon_learned/
$OCP evaluate --task dungeon --maps $DATA/test --methods grl-snam --checkpoint runs/dungeon_nav --figure-map 72.png \
    --set online.adapt=false --out paper/results/dungeon_learned_noadapt --workers "$W"

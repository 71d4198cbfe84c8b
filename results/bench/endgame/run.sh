#!/usr/bin/env bash
# The SQP endgame (solver.sqp_endgame = 2: the augmented Lagrangian until a start is feasible at
# a multiplier update with a penalty of at least solver.endgame_penalty, SQP steps of 2 rounds
# from there) against the default (off), side by side: `jaxwalk bench search` of the first 32
# starts of the paper case and of the first 16 of sweeps/gaits.toml's short quick step (whose
# minima the penalty schedule moved before, results/bench/penalty_growth), each run in a process
# of its own. VARIANTS lists R:MU pairs (default: off, R = 2 from the first feasible update, and
# R = 2 from a feasible update at a penalty >= 1e4). Run from the repository root at commit
# 01b7700, where the endgame was built (its options were removed again after this benchmark:
# summary.md); the runs of eg0 and eg2 ran at 7b3011d (the same solver, without
# endgame_penalty).
set -euo pipefail
out=results/bench/endgame
for v in ${VARIANTS:-0:0 2:0 2:1e4}; do
  eg=${v%%:*} mu=${v##*:}
  tag=eg${eg}$([ "$mu" = 0 ] || echo "_mu$mu")
  jaxwalk bench search --starts 32 --sqp-endgame "$eg" --endgame-penalty "$mu" \
    --against results/paper/paper/solutions.npz --out "$out/paper_$tag"
  jaxwalk bench search --config sweeps/gaits.toml --starts 16 --sqp-endgame "$eg" \
    --endgame-penalty "$mu" --against results/gaits/short_quick/solutions.npz \
    --out "$out/short_quick_$tag"
done

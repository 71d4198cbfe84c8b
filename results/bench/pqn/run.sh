#!/usr/bin/env bash
# The partitioned quasi-Newton term (solver.quasi_newton = "partitioned": one Powell-damped BFGS
# matrix per via point of its 36 state components) against the default (one BFGS matrix of the
# 108 variables), side by side: `jaxwalk bench search` of the first 32 starts of the paper case
# and of the first 16 of sweeps/gaits.toml's short quick step, each run in a process of its own,
# one after the other. Run from the repository root at commit cac31d7, where the option was built
# (it was removed in the next commit; summary.md). The short quick step's two were not run.
set -euo pipefail
out=results/bench/pqn
for qn in bfgs partitioned; do
  jaxwalk bench search --starts 32 --quasi-newton "$qn" \
    --against results/paper/paper/solutions.npz --out "$out/paper_$qn"
done
for qn in bfgs partitioned; do
  jaxwalk bench search --config sweeps/gaits.toml --starts 16 --quasi-newton "$qn" \
    --against results/gaits/short_quick/solutions.npz --out "$out/short_quick_$qn"
done

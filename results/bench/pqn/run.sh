#!/usr/bin/env bash
# The partitioned quasi-Newton term (solver.quasi_newton = "partitioned": one Powell-damped BFGS
# matrix per via point of its 36 state components) against the default (one BFGS matrix of the
# 108 variables), side by side: `jaxwalk bench search` of the first 32 starts of the paper case,
# each run in a process of its own, one after the other. Run from the repository root at commit
# cac31d7, where the option was built (it was removed in the next commit; summary.md).
set -euo pipefail
out=results/bench/pqn
for qn in bfgs partitioned; do
  jaxwalk bench search --starts 32 --quasi-newton "$qn" \
    --against results/paper/paper/solutions.npz --out "$out/paper_$qn"
done

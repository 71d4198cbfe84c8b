#!/usr/bin/env bash
# The Gram matrix without the rows' known zeros (commit 410477f) against the commit before it
# (b9c296c): `jaxwalk bench search` of the paper case's first 32 starts, each run in a process of
# its own, the two commits taking turns twice. Run from the repository root at 410477f, with
# b9c296c checked out at $OLD (`git worktree add /tmp/old b9c296c`).
set -euo pipefail
OLD=${OLD:-/tmp/old}
here=$(pwd)
out=results/bench/gram
for r in 1 2; do
  (cd "$OLD" && PYTHONPATH="$OLD" jaxwalk bench search --starts 32 \
    --against results/paper/paper/solutions.npz --out "$here/$out/b9c296c_r$r")
  jaxwalk bench search --starts 32 --against results/paper/paper/solutions.npz \
    --out "$out/410477f_r$r"
done

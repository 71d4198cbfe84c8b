#!/usr/bin/env bash
# Sines and cosines computed once (kinematics._cos_sin) against the commit before it (618656e),
# and the same with XLA's YNN fusions switched off: `jaxwalk bench search` of the paper case's
# first 32 starts, each run in a process of its own, the three taking turns twice. Run from the
# repository root at the new commit, with 618656e checked out at $OLD
# (`git worktree add --detach /tmp/old 618656e`).
set -euo pipefail
OLD=${OLD:-/tmp/old}
NEW=$(git rev-parse --short HEAD)
here=$(pwd)
out=results/bench/sincos
for r in 1 2; do
  (cd "$OLD" && PYTHONPATH="$OLD" jaxwalk bench search --starts 32 \
    --against results/paper/paper/solutions.npz --out "$here/$out/618656e_r$r")
  jaxwalk bench search --starts 32 --against results/paper/paper/solutions.npz \
    --out "$out/${NEW}_r$r"
  XLA_FLAGS="--xla_cpu_experimental_ynn_fusion_type=" jaxwalk bench search --starts 32 \
    --against results/paper/paper/solutions.npz --out "$out/${NEW}_noynn_r$r"
done

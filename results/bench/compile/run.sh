#!/bin/sh
# What compiling costs a sweep (sweeps/compile_bench.toml: 6 gaits of the library grid, 2
# starts each), before and after the stored CPU executables (programs.py), one after the other
# on this machine: the commit before them (8bcaa2c, a checkout at $REF, where its children run
# and import it; this commit's bench reads their logs) and this commit, each bench on a cache
# that starts empty. Part 1: runs of 2, 2 and 1 CPU devices at the default pool (the 1-device
# run holds 12 lanes on its device, not 6, so its programs are others). Part 2: runs of 2 and 1
# devices at --pool 6, 6 lanes per device in both, the same programs under two device counts.
# Then compare.py writes summary.md. Run from the repository's root: sh run.sh [1] [2].
set -e
ROOT=$(pwd)
REF=${REF:-/work/ref}
OUT=$ROOT/results/bench/compile
PY=${PY:-$ROOT/.venv/bin/python}
ref() {  # bench_compile of this commit driving 8bcaa2c's sweeps
  (cd "$REF" && $PY -c "import sys; sys.path.insert(0, '$ROOT'); from jaxwalk.bench import bench_compile; bench_compile($1, out='$2')")
}
for part in ${*:-1 2}; do
  if [ "$part" = 1 ]; then
    ref "devices=[2, 2, 1]" "$OUT/compile_8bcaa2c.json"
    $PY -m jaxwalk.cli bench compile --devices 2,2,1 --out "$OUT"
  else
    ref "devices=[2, 1], pool=6" "$OUT/counts/compile_8bcaa2c.json"
    $PY -m jaxwalk.cli bench compile --devices 2,1 --pool 6 --out "$OUT/counts"
  fi
done
$PY "$OUT/compare.py"

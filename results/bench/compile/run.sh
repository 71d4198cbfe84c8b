#!/bin/sh
# What compiling costs a sweep (sweeps/compile_bench.toml: 6 gaits of the library grid, 2
# starts each), before and after the stored CPU executables, one after the other on this
# machine, each bench on a cache that starts empty. The stored executables were reverted in
# a86d97e, so both sides run from checkouts: $REF at 8bcaa2c (before them) and $NEW at 6fb07ba
# (with them; part 1 ran at 378d530, the same programs.py). The sweeps run in each checkout and
# import it; this commit's `bench_compile` drives them and reads their logs.
# Part 1: runs of 2, 2 and 1 CPU devices at the default pool (the 1-device run holds 12 lanes
# on its device, not 6, so its programs are others). Part 2: runs of 2 and 1 devices at
# --pool 6, 6 lanes per device in both, the same programs under two device counts.
# Then compare.py writes summary.md. Run from the repository's root: sh run.sh [1] [2].
set -e
ROOT=$(pwd)
REF=${REF:-/work/ref}
NEW=${NEW:-/work/new}
OUT=$ROOT/results/bench/compile
PY=${PY:-$ROOT/.venv/bin/python}
bench() {  # bench_compile of this commit driving the sweeps of checkout $1
  (cd "$1" && $PY -c "import sys; sys.path.insert(0, '$ROOT'); from jaxwalk.bench import bench_compile; bench_compile($2, out='$3')")
}
for part in ${*:-1 2}; do
  if [ "$part" = 1 ]; then
    bench "$REF" "devices=[2, 2, 1]" "$OUT/compile_8bcaa2c.json"
    bench "$NEW" "devices=[2, 2, 1]" "$OUT/compile.json"
  else
    bench "$REF" "devices=[2, 1], pool=6" "$OUT/counts/compile_8bcaa2c.json"
    bench "$NEW" "devices=[2, 1], pool=6" "$OUT/counts/compile.json"
  fi
done
$PY "$OUT/compare.py"

#!/bin/bash
# The SQP steps' rounds and first penalty on the first 24 paper starts, each in a process of its
# own, one after the other (commit 74ad7ae, alone on the 2-core AMD EPYC but for this scan):
cd "$(dirname "$0")/../../.."
for n in r3_p1 r3_p100 r5_p10 r2_p10 r3_p10; do
  jaxwalk bench search --config results/bench/sqp_scan/$n/config.toml --starts 24 --pool 24 \
    --out results/bench/sqp_scan/$n
done
python3 results/bench/sqp_scan/compare.py > results/bench/sqp_scan/compare.md

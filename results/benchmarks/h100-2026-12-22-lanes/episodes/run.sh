#!/usr/bin/env bash
# The cycle with the lanes rule of this tree, and whole episodes on the fused backend (GPU) against the cpu backend (16 host cores).
set -u
r=$OUT/r; mkdir -p $r
cd benchmarks
timeout 120 python3 rollout_throughput.py --backends fused --terrains rectangles --populations 30,1024,2048,4096 --cycle 4 --repeats 3 --json $r/cycle.json > $r/cycle.log 2>&1; echo "cycle exit $?"
timeout 90 python3 fused_tuning.py --terrain rectangles --blocks 32 --efforts 4/4 --repeats 3 --populations 1024,2048,4096 --variants lanes=1,lanes=2,lanes=4,lanes=8 --json $r/tiers.json > $r/tiers.log 2>&1; echo "tiers exit $?"
timeout 330 python3 backend_grid.py --backends fused,cpu --trials 4 --out $r/episodes > $r/episodes.log 2>&1; echo "episodes exit $?"
tar czf $OUT/r.tgz -C $OUT r
grep -A6 "^terrain" $r/cycle.log; grep -A14 "^variant" $r/tiers.log; tail -25 $r/episodes.log

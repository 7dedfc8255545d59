#!/usr/bin/env bash
# (A record: .ab/ held the kernel.py of the commit before, git-ignored; run from the project root with OUT set.)
# A/B on one warm GPU: the world list (this tree) against all world geoms a step (.ab/kernel_prewindow.py).
set -u
r=$OUT/r; mkdir -p $r
k=mjx_imagine/physics/fused/kernel.py
cp $k /tmp/kernel_new.py
cd benchmarks
tune() { timeout "$2" python3 fused_tuning.py --blocks 32 --efforts 4/4 --repeats 3 "${@:3}" --json $r/$1.json > $r/$1.log 2>&1; echo "$1 exit $?"; }
tune new_a 150 --terrain rectangles --populations 32,4096,16384,65536 --variants default,lanes=1,lanes=8
cp ../.ab/kernel_prewindow.py ../$k
tune old_a 150 --terrain rectangles --populations 32,4096,16384,65536 --variants default,lanes=1,lanes=8
cp /tmp/kernel_new.py ../$k
tune new_b 90 --terrain rectangles --populations 32,4096,16384,65536 --variants default,lanes=1,lanes=8
for t in flat rectangles spheres staircase alternator; do
  tune check_$t 60 --terrain $t --populations 4096 --variants default,lanes=8 --check 1024 --repeats 1
done
timeout 200 python3 rollout_throughput.py --backends fused,mjx --terrains rectangles --populations 30,1024,4096 --cycle 4 --repeats 3 --json $r/cycle.json > $r/cycle.log 2>&1; echo "cycle exit $?"
timeout 90 python3 rollout_throughput.py --backends fused --terrains rectangles --populations 16384,65536,262144 --repeats 3 --json $r/large.json > $r/large.log 2>&1; echo "large exit $?"
for f in new_a old_a new_b check_flat check_rectangles check_spheres check_staircase check_alternator; do echo "== $f"; grep -A14 "^variant" $r/$f.log | grep -v "^variant"; done
grep -A8 "^terrain" $r/cycle.log; grep -A5 "^terrain" $r/large.log

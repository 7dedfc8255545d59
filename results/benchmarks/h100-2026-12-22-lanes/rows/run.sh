#!/usr/bin/env bash
# (A record: .ab/ held the kernel.py of the commit before, git-ignored; run from the project root with OUT set.)
# A/B on one warm GPU: the slim rows (this tree) against nine row vectors (.ab/kernel_rows9.py).
set -u
r=$OUT/r; mkdir -p $r
k=mjx_imagine/physics/fused/kernel.py
cp $k /tmp/kernel_new.py
cd benchmarks
tune() { timeout "$2" python3 fused_tuning.py --terrain rectangles --blocks 32 --efforts 4/4 --repeats 3 "${@:3}" --json $r/$1.json > $r/$1.log 2>&1; echo "$1 exit $?"; }
tune new_check 200 --populations 32,4096,16384 --variants lanes=1,lanes=1+tol=1e-6,lanes=1+tol=1e-5,lanes=8,lanes=8+tol=1e-6 --check 1024
cp ../.ab/kernel_rows9.py ../$k
tune old_a 120 --populations 32,4096,16384 --variants lanes=1,lanes=8
cp /tmp/kernel_new.py ../$k
tune new_a 120 --populations 32,4096,16384 --variants lanes=1,lanes=8
timeout 200 python3 rollout_throughput.py --backends fused,mjx --terrains rectangles --populations 30,1024,4096 --cycle 4 --repeats 3 --json $r/cycle.json > $r/cycle.log 2>&1; echo "cycle exit $?"
for f in new_check old_a new_a; do echo "== $f"; grep -A20 "^variant" $r/$f.log; done
tail -5 $r/cycle.log

#!/usr/bin/env bash
# The new kernel's ranking on five courses and its lanes at a few p, on the card.
set -uo pipefail
r=$OUT/r; mkdir -p $r
export PYTHONUNBUFFERED=1 PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=/tmp/wc_new
run() { local name=$1 limit=$2; shift 2; echo "== $name t=$SECONDS"; timeout $limit python3 "$@" --json $r/$name.json > $r/$name.log 2>&1; echo "   exit $? t=$SECONDS"; }
for t in flat rectangles spheres staircase alternator; do
  run check_$t 70 benchmarks/fused_tuning.py --terrain $t --populations 4096 --blocks 32 --efforts 4/4 --check 1024 --repeats 1
done
run lanes 200 benchmarks/fused_tuning.py --terrain rectangles --populations 32,1024,4096,16384 --blocks 32 --variants lanes=1,lanes=2,lanes=4,lanes=8 --efforts 4/4 --repeats 3
cd $OUT && tar czf c3.tgz r
for f in $r/*.log; do echo "### $f"; tail -8 $f; done

#!/usr/bin/env bash
# A/B on the card: the fused kernel of 9023e85 (.ab/old) against this tree's, alternating, one call.
set -uo pipefail
cat /tmp/warp_a .warp/b/part | xz -d | tar x -C /tmp/site || exit 1
r=$OUT/r; mkdir -p $r
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv | tee $r/gpu.txt
ab() {  # ab NAME LIMIT VERSION(old|new) SCRIPT ARGS...
  local name=$1 limit=$2 v=$3 script=$4; shift 4
  local root=$PWD; [ $v = old ] && root=$PWD/.ab/old
  echo "== $name (limit ${limit}s) t=$SECONDS"
  PYTHONPATH=/tmp/site:$root WARP_CACHE_PATH=/tmp/wc_$v timeout $limit python3 $root/benchmarks/$script "$@" --json $r/$name.json > $r/$name.log 2>&1
  echo "   exit $? t=$SECONDS"
}
for v in new old; do
  ab tp_$v 150 $v rollout_throughput.py --backends fused --terrains rectangles --populations 30,1024,4096,16384 --cycle 4 --repeats 3
done
ab large_new 60 new rollout_throughput.py --backends fused --terrains rectangles --populations 65536,262144 --repeats 3
# compile: this tree's script, each package
for v in new old; do
  echo "== compile_$v t=$SECONDS"
  root=$PWD; [ $v = old ] && root=$PWD/.ab/old
  PYTHONPATH=/tmp/site:$root timeout 100 python3 benchmarks/fused_compile.py --lanes 1,8 --targets sm90 --json $r/compile_$v.json > $r/compile_$v.log 2>&1
  echo "   exit $? t=$SECONDS"
done
for v in old new; do
  ab tp2_$v 100 $v rollout_throughput.py --backends fused --terrains rectangles --populations 30,4096 --cycle 4 --repeats 5
done
cd $OUT && tar czf ab.tgz r
for f in $r/tp_new.log $r/tp_old.log $r/tp2_new.log $r/tp2_old.log $r/large_new.log $r/compile_new.log $r/compile_old.log; do echo "### $f"; tail -12 $f; done

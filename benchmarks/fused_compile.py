"""The fused kernel's cold compile, apart from any run: Warp's code generation and the compiler's
work for each threads-a-robot count, for a CUDA architecture (Warp's NVRTC, which needs no GPU: the
same compile a card's first run pays) and for Warp's CPU device (one lane, as the backend runs it
there). Each setting in a fresh process with an empty kernel cache, so that nothing is warm.

    python benchmarks/fused_compile.py --lanes 1,8 --targets sm90,cpu --repeats 2 --json out.json

Prints the versions first, one JSON row per compile as it goes (seconds of code generation and of
compile, the CUDA source's size and the binary's), a table of medians last.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from _common import csv, emit, header, write_json


def one(lanes: int, target: str, course_name: str) -> dict:
    """One cold compile in this process (run by main in a child of its own)."""
    import warp as wp

    cache = tempfile.mkdtemp(prefix="fused-compile-")
    wp.config.kernel_cache_dir = cache
    wp.config.quiet = True
    wp.init()
    from mjx_imagine import world
    from mjx_imagine.physics.fused import kernel, model
    from mjx_imagine.terrain import resolve

    planar = model.read(world.imagination_model(resolve(course_name)))
    cuda = target != "cpu"
    t0 = time.perf_counter()
    kernels = kernel.build(planar, lanes=lanes, cuda=cuda, fast_math=cuda)  # the backend's options
    generated = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cuda:
        wp.compile_aot_module(kernels.rollout.module, arch=int(target[2:]), module_dir=cache)
    else:
        wp.load_module(kernels.rollout.module, device="cpu")
    compiled = time.perf_counter() - t0
    files = [f for f in pathlib.Path(cache).rglob("*") if f.is_file()]
    size = lambda *suffixes: sum(f.stat().st_size for f in files if f.suffix in suffixes)  # noqa: E731
    return {"lanes": lanes, "target": target, "course": course_name, "generate_s": round(generated, 2),
            "compile_s": round(compiled, 2), "source_kb": round(size(".cu", ".cpp") / 1e3),
            "binary_kb": round(size(".cubin", ".o") / 1e3)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lanes", type=csv(int), default=[1, 8])
    ap.add_argument("--targets", type=csv(str), default=["sm90", "cpu"],
                    help="smNN (a CUDA architecture, compiled by NVRTC) or cpu")
    ap.add_argument("--course", default="rectangles")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json")
    ap.add_argument("--one", nargs=3, metavar=("LANES", "TARGET", "COURSE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(one(int(args.one[0]), args.one[1], args.one[2])))
        return
    for t in args.targets:
        if t != "cpu" and not (t.startswith("sm") and t[2:].isdigit()):
            ap.error(f"target {t!r}: smNN or cpu")
    device = header()
    rows = []
    for _ in range(args.repeats):
        for target in args.targets:
            for lanes in args.lanes if target != "cpu" else [1]:
                r = subprocess.run([sys.executable, __file__, "--one", str(lanes), target, args.course],
                                   capture_output=True, text=True)
                if r.returncode:
                    sys.exit(f"fused_compile: lanes {lanes} for {target} failed:\n{r.stderr[-2000:]}")
                emit(rows, json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"\n{'target':>6} {'lanes':>5} {'generate s':>10} {'compile s':>9} {'source kB':>9} {'binary kB':>9}")
    for target in args.targets:
        for lanes in args.lanes if target != "cpu" else [1]:
            mine = [r for r in rows if r["target"] == target and r["lanes"] == lanes]
            med = lambda k: statistics.median(r[k] for r in mine)  # noqa: E731
            print(f"{target:>6} {lanes:>5} {med('generate_s'):>10.2f} {med('compile_s'):>9.2f} "
                  f"{med('source_kb'):>9.0f} {med('binary_kb'):>9.0f}")
    write_json(args.json, {"device": device, "rows": rows})


if __name__ == "__main__":
    main()

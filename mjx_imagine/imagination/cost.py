"""What `--backend auto` decides by: the wall seconds a run costs on the cpu backend and on mjx, at the
run's population on this machine, compile included, from figures measured on both.

    cost.choose(population=32, generations=4, moves=15, platform="gpu", cores=16)  # -> "cpu"

A run of `moves` planned moves imagines generations x moves seconds of p robots; each backend's cost
is its compile plus that many one-second imaginations:

    cpu: CPU_COMPILE + imagined_seconds x (CPU_CALL + p x CPU_CORE_SECONDS / cores)
    mjx: MJX_COMPILE (MJX_COMPILE_CACHED when the compilation cache holds programs)
         + imagined_seconds x (MJX_CALL + p x MJX_ROBOT)

    fused (a CUDA GPU and warp-lang): FUSED_COMPILE (FUSED_COMPILE_CACHED)
         + imagined_seconds x (FUSED_CALL + p x FUSED_ROBOT)
    fused on Warp's CPU device (no accelerator, warp-lang): FUSED_CPU_COMPILE
         + imagined_seconds x (CPU_CALL + p x CPU_CORE_SECONDS / FUSED_CPU_SPEEDUP / cores)

and auto takes the cheapest. Without an accelerator (JAX on the CPU) mjx is never the cheaper
(benchmarks/RESULTS.md: the cpu backend is several times faster on a CPU at every p): auto is the
cpu backend there, or with warp-lang the fused backend where its kernel's speed pays for its
compile. The rule takes that compile cold whatever the caches hold: it cannot know Warp's kernel
cache, and a run that found the kernel compiled is only quicker than it expected.

The figures, all from ../shared/measurements/h100-2026-12-21/ (one NVIDIA H100 80GB HBM3 with 16
host cores, jax 0.11.2, mujoco 4.1.0, mujoco-mjx 4.1.0, 2026-12-21):
- cpu backend, cpu16.json (benchmarks/rollout_throughput.py --backends cpu --terrains rectangles
  --populations 32,256,4096 on 16 threads): 0.0097, 0.037 and 0.612 wall s per one-second
  imagination at p = 32, 256, 4,096. Linear in p per core: 0.612 s x 16 cores / 4,096 robots =
  2.39e-3 core s a robot; the 0.005 s left at p = 32 is the call's own cost. Its jitted search
  compiles in about 1 s (compile_s at p = 32).
- mjx on the H100, cycle_default.json: 0.146 and 0.247 wall s per imagination at p = 4,096 and
  16,384, i.e. 8.2e-6 s a robot over a floor of 0.11 s: a step is 218 kernels launched one after
  another, 0.55 ms whatever p at small p (profile_rectangles.log, p = 30; 200 steps a second).
- mjx's compile: the quick start's compile line read 30 s with nothing cached
  (plan_auto_default.log, p = 32), and 22 s then 6 s for two runs one after the other with the
  persistent compilation cache (README.md there, "Also seen").
- the fused backend, one NVIDIA H100 80GB HBM3 (16 host cores, Python 3.12.3, jax 0.11.2, mujoco
  4.1.0, warp-lang 1.19.0, 2026-12-22; results/benchmarks/h100-2026-12-22-lanes/, its README gives
  the commands): 12.0 to 13.0 ms per one-second imagination at p = 30 (8 lanes a robot), 18 ms at
  4,096, 107 ms at 65,536 and 420 ms at 262,144 (1.6e-6 s a robot as the card fills). Its compile,
  Warp's kernel through NVRTC and the jitted cycle: 24 s with nothing in Warp's kernel cache
  (episodes/cycle.log, p = 30), 3.2 s once the cache holds the kernel (near/printed.txt, p = 30).
- the fused backend on Warp's CPU device (results/benchmarks/cpu_fused_throughput.*, the 2-core AMD
  EPYC development CPU, 2026-12-22, commit 8471958's kernel, one run beside the cpu backend on the
  same cores): 3.0x to 3.7x the cpu backend's robot-seconds a second on rectangles and spheres at
  p = 256 and 1,024 (the rule takes the least, 3.0x; the kernel since is 1.08x to 1.22x faster,
  results/benchmarks/cpu-fused-passes/). Its cold compile on that CPU (fused_compile.py --targets
  cpu): 18.7 s on 2026-12-22 and 9.5 s on 2026-12-25 (the machine's speed moves from hour to hour;
  the rule takes the slower) plus the search's jitted functions.
Between those cards and core counts the rule scales the cpu backend by the cores it has and takes
the H100's figures for any accelerator: a slower GPU moves the break-even up, not the ranking at the
small and large ends. With the figures above on 16 cores and g = 4 over 15 moves (the quick start's
run), mjx is the cheaper from p = 4,168 with nothing cached and from p = 1,335 with a warm cache;
with warp-lang the fused backend from p = 2,641 and 296, and mjx nowhere. Without an accelerator,
with warp-lang, the fused backend on Warp's CPU device is the cheaper from p = 3,180 on 16 cores and
from p = 398 on 2.
"""

from __future__ import annotations

CPU_CORE_SECONDS = 2.39e-3  # core s a robot per imagined second (cpu16.json, p = 4,096 on 16 threads)
CPU_CALL = 0.005  # s a call whatever p (cpu16.json, p = 32: 0.0097 s, 0.0048 of it the robots)
CPU_COMPILE = 1.0  # s: the search's jitted functions (cpu16.json compile_s, p = 32)
MJX_CALL = 0.11  # s an imagination at small p: 200 steps x 0.55 ms (profile_rectangles.log)
MJX_ROBOT = 8.2e-6  # s a robot (cycle_default.json: 0.146 s at p = 4,096, 0.247 s at 16,384)
MJX_COMPILE = 30.0  # s with nothing cached (plan_auto_default.log, p = 32)
MJX_COMPILE_CACHED = 6.0  # s with the programs in the persistent cache (the README there)
FUSED_CALL = 0.012  # s an imagination at small p: a robot's 200 serial steps (H100, p = 30, 8 lanes)
FUSED_ROBOT = 1.55e-6  # s a robot (H100: 107 ms at p = 65,536, 420 ms at 262,144; 18 ms at 4,096)
FUSED_COMPILE = 24.0  # s: Warp's kernel through NVRTC and the cycle, nothing cached (H100, p = 30)
FUSED_COMPILE_CACHED = 3.2  # s with the kernel in Warp's cache (H100, p = 30)
FUSED_CPU_SPEEDUP = 3.0  # the fused kernel on Warp's CPU device against the cpu backend, same cores
FUSED_CPU_COMPILE = 20.0  # s: Warp's CPU compile of the kernel, cold (18.7 s), and the search's (1 s)
RUN_MOVES = 15  # planned moves of a typical run: the quick start's (plan_auto_default.log)


def seconds(backend: str, population: int, generations: int, moves: int, cores: int,
            cached: bool = False, platform: str = "gpu") -> float:
    """The estimated wall seconds of a run's imagination on `backend` ("cpu", "mjx" or "fused"),
    compile included; the fused backend's on `platform` (its CPU figures for "cpu")."""
    imagined = generations * moves
    if backend == "cpu":
        return CPU_COMPILE + imagined * (CPU_CALL + population * CPU_CORE_SECONDS / max(cores, 1))
    if backend == "fused" and platform == "cpu":
        return FUSED_CPU_COMPILE + imagined * (
            CPU_CALL + population * CPU_CORE_SECONDS / FUSED_CPU_SPEEDUP / max(cores, 1))
    if backend == "mjx":
        return (MJX_COMPILE_CACHED if cached else MJX_COMPILE) + imagined * (MJX_CALL + population * MJX_ROBOT)
    if backend == "fused":
        return (FUSED_COMPILE_CACHED if cached else FUSED_COMPILE) + imagined * (FUSED_CALL + population * FUSED_ROBOT)
    raise ValueError(f"no cost figures for the {backend!r} backend")


def choose(population: int, generations: int = 4, moves: int = RUN_MOVES, platform: str = "cpu",
           cores: int = 1, cached: bool = False, fused: bool = False) -> str:
    """"cpu", "mjx" or "fused": the cheapest for this run on this machine. platform: JAX's default
    backend ("cpu", "gpu", "tpu"); cores: the cpu backend's threads; cached: whether the persistent
    compilation cache holds programs (a compile then costs MJX_COMPILE_CACHED); fused: whether the
    fused backend can run here (warp-lang: on a CUDA GPU, or without an accelerator on Warp's CPU
    device)."""
    if platform == "cpu":
        candidates = ["cpu"] + (["fused"] if fused else [])
    else:
        candidates = ["cpu", "mjx"] + (["fused"] if fused and platform == "gpu" else [])
    return min(candidates, key=lambda b: seconds(b, population, generations, moves, cores, cached, platform))

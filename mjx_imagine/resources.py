"""What a request needs and what the machine has, checked before any work.

A request (population p and generations g, a number of runs of them, worker processes) needs memory
for the imagined robots alive at once and time for every imagined robot-second it asks for.
`check_request` estimates both from the figures below (measured; each says where and how) and the
machine (free memory from /proc/meminfo and the cgroup limit; an accelerator's free memory from
jax), and refuses with one line (InputError: exit 2) a request that cannot fit, or one that may
take longer than MAX_SECONDS at the fastest measured rate with every run going to its time cap (the
estimate's upper end: a request is refused when it might not end, not only when it cannot).
A request that passes starts; the Need it returns says what it may take, for a progress line.

    from mjx_imagine import resources
    need = resources.check_request("cpu", population=5, generations=30, max_seconds=300)
    need.describe()   # "about 1.2 MB of memory; 0.12 s to 35 s of imagining at up to 1,504 ..."

    # several configs, runs and workers (the trials grid):
    need = resources.check(resources.estimate("cpu", [(30, 5), (2, 30)], runs=40, workers=2))

Pure Python: nothing is imported at import time but the standard library; jax is imported only to
find the platform and the device memory of the mjx and warp backends when they are not given, and
with mujoco for their versions in machine(), the description a study or a session records.
"""

from __future__ import annotations

import math
import os
import pathlib
import platform as platform_module
from typing import NamedTuple

from mjx_imagine.errors import InputError

# ------------------------------------------------------------------------------------------------
# Measured figures. Memory per imagined robot alive at once, in bytes, measured on the 2-core CPU
# (Intel Xeon, 23 GB, Python 3.11.7, jax 0.10.2, mujoco 4.1.0, 2026-12-18) on rectangles with the
# default imagination (5 ms: STEPS = 200 steps an imagined second); benchmarks/RESULTS.md,
# "Start-up, compile time and resources".
STEPS = 200

# cpu: mujoco.rollout returns every step's full physics state, nstep x 15 doubles a robot (the
# imagination model has no sensors): 24,000 bytes. With the guard's temporaries (cpu.flagged) the
# peak tracemalloc saw over Imagination.imagine grew by 60,809 bytes a robot between p = 500 and
# p = 2,000, i.e. 304 bytes a robot a step; it scales with the steps of an imagined second.
CPU_BYTES_PER_ROBOT_STEP = 304
# cpu: one MjData of the imagination model per rollout thread (RSS over 200 of them).
CPU_BYTES_PER_THREAD = 464_000
# mjx: XLA's compiled.memory_analysis() of kernel.imagine_population compiled for p = 256 and
# p = 1,024 on the CPU: temporaries + arguments + outputs grew by 12,996 bytes a robot (the scans
# carry one step's state, so this does not grow with the steps). Counted on the accelerator's
# memory where there is one, on the host's otherwise.
MJX_BYTES_PER_ROBOT = 12_996
# warp: memory_analysis() of the same program on MuJoCo Warp (compiled for p = 256 and 1,024 on the
# CPU) grew by 34,985 bytes a robot, of which 5,376 are the Data's buffers that make_data
# preallocates (WARP_CONTACTS = 32 contacts and WARP_NJMAX = 160 constraint rows a robot).
WARP_BYTES_PER_ROBOT = 34_985
# fused: the kernel's arrays for the tumblebot (physics/fused/kernel.py): the constraint rows'
# scratch (64 rows x 7 dofs, and 9 vectors of 64) and the start, rates and outputs, float32; the
# state itself lives in the thread.
FUSED_BYTES_PER_ROBOT = 4 * (64 * 7 + 9 * 64 + 3 * 7 + 4 + 1)
# A worker process of `trials` that imported JAX and MuJoCo and planned a run (30 x 30 on
# rectangles, 2 threads): VmRSS 510 MB, less the 20 MB of grid tasks the measuring process held.
PROCESS_BYTES = 490_000_000
# A run of a grid held in the parent until it ends (its Run, its task with its PlanConfig, its cost):
# tracemalloc over the 12,000 runs of the paper's grid with 250 trials, 1,674 bytes a run.
RUN_BYTES = 1_700

# The cost of a move beyond its imagined robot-seconds: the real world's second and the search, on the
# 2-core CPU worth about 25 imagined robot-seconds (the trials ETA's figure).
MOVE_OVERHEAD = 25

# The fastest measured imagined robot-seconds per wall second (ISPS; benchmarks/RESULTS.md), for
# the time bound: (backend, platform) -> (ISPS, per core (True) or per device (False), where).
RATES = {
    ("cpu", "any"): (752.0, True, "1,504 ISPS on the 2-core CPU, p = 1,000"),
    ("mjx", "cpu"): (93.0, True, "185 ISPS on the 2-core CPU, p = 256"),
    ("mjx", "accelerator"): (68_413.0, False, "68,413 ISPS on an H100, p = 16,384"),
    ("warp", "cpu"): (1.5, True, "3 ISPS on the 2-core CPU, p = 8"),
    # Not yet measured on a GPU: taken as mjx's figure there.
    ("warp", "accelerator"): (68_413.0, False, "mjx's 68,413 ISPS on an H100 (warp not measured)"),
    ("fused", "cpu"): (830.0, True, "1,662 ISPS on the 2-core CPU, p = 1,024"),
    ("fused", "accelerator"): (321_490.0, False, "321,490 ISPS on an H200, p = 16,384"),
}

MAX_SECONDS = 30 * 86400  # a request that may not end within 30 days is refused, not started

# ------------------------------------------------------------------------------------------------
# The machine


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def cpu_model() -> str:
    """The processor's name ("Intel(R) Xeon(R) ..."): /proc/cpuinfo's model name, else what the
    platform module says (often "" on Linux, hence /proc)."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform_module.processor()


def machine() -> dict:
    """The machine and the versions, for a study's or a session's record; imports jax and mujoco."""
    import jax
    import mujoco

    return {"cpu": cpu_model(), "cpu_count": os.cpu_count(), "platform": platform_module.platform(),
            "python": platform_module.python_version(), "jax": jax.__version__,
            "mujoco": mujoco.__version__}


def free_memory() -> int | None:
    """Bytes this process may still allocate: /proc/meminfo's MemAvailable, lowered to the cgroup's
    limit less its use where one is set; None where neither can be read (not Linux)."""
    free = None
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                free = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    try:  # cgroup v2
        limit = pathlib.Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(pathlib.Path("/sys/fs/cgroup/memory.current").read_text())
        if limit != "max":
            room = max(0, int(limit) - used)
            free = room if free is None else min(free, room)
    except (OSError, ValueError):
        pass
    return free


def platform() -> str:
    """jax's default platform ("cpu", "gpu", "tpu"); imports jax."""
    import jax

    return jax.default_backend()


def device_free_memory() -> int | None:
    """Free bytes on jax's first device (its allocator's limit less what it holds), None on the CPU
    or where the device does not say; imports jax."""
    import jax

    device = jax.devices()[0]
    if device.platform == "cpu":
        return None
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001 - a device that cannot say is one we do not check
        return None
    if "bytes_limit" not in stats:
        return None
    return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))


# ------------------------------------------------------------------------------------------------
# Estimates


def bytes_per_robot(backend: str, steps: int = STEPS) -> int:
    """Memory one imagined robot alive at once needs on `backend` ("cpu", "mjx", "warp", "fused")."""
    if backend == "cpu":
        return CPU_BYTES_PER_ROBOT_STEP * steps
    if backend == "mjx":
        return MJX_BYTES_PER_ROBOT
    if backend == "warp":
        return WARP_BYTES_PER_ROBOT
    if backend == "fused":
        return FUSED_BYTES_PER_ROBOT
    raise ValueError(f"unknown backend {backend!r}")


def rate(backend: str, on: str, ncores: int | None = None, devices: int = 1) -> tuple[float, str]:
    """(ISPS, in words): the fastest measured rate of `backend` on platform `on` (RATES), scaled
    to this machine's cores or devices."""
    key = (backend, "any") if backend == "cpu" else (backend, "cpu" if on == "cpu" else "accelerator")
    isps, per_core, _ = RATES[key]
    n = (ncores or cores()) if per_core else devices
    unit = "core" if per_core else "device"
    return isps * n, f"{isps * n:,.0f} imagined robot-seconds a second on {_count(n, unit, unit + 's')}"


def size(nbytes: float) -> str:
    """Bytes for a message: "850 MB", "23 GB", "6.1 TB"."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if nbytes >= scale or unit == "MB":
            v = nbytes / scale
            return f"{v:.2g} {unit}" if v < 10 else f"{v:,.0f} {unit}"
    return ""  # unreachable


def duration(seconds: float) -> str:
    """Seconds for a message: "45 s", "12 min", "5.2 h", "38 days", "3.2 years"."""
    for unit, scale in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= scale * (2 if unit in ("years", "days") else 1):
            v = seconds / scale
            return f"{v:.2g} {unit}" if v < 10 else f"{v:,.0f} {unit}"
    return f"{seconds:.2g} s" if seconds < 10 else f"{seconds:.0f} s"


class Need(NamedTuple):
    """What a request needs (estimate) against what there is (check fills free and device_free)."""

    backend: str
    platform: str  # "cpu" or the accelerator's platform
    subject: str  # what needs the memory, for messages ("p = 100,000,000")
    plural: bool  # whether subject takes "need" rather than "needs"
    work: str  # what takes the time, for messages ("g = 30 with p = 5", "480 runs")
    runs_phrase: str  # how the shortest time was counted: "its first move alone", "one move a run"
    robots: int  # imagined robots alive at once
    host_bytes: int  # host memory: robots (cpu platform), worker processes, the grid's runs
    device_bytes: int  # accelerator memory: the robots of the mjx and warp backends there
    why: str  # what most of the memory is for, for messages
    seconds_min: float  # every run ending after one move, at the fastest measured rate
    seconds_max: float  # every run going to its time cap, at that rate
    rate: float  # imagined robot-seconds per wall second assumed
    rate_source: str
    free: int | None = None
    device_free: int | None = None

    def describe(self) -> str:
        """One line: memory and time, for a progress line."""
        mem = size(self.host_bytes + self.device_bytes)
        lo, hi = duration(self.seconds_min), duration(self.seconds_max)
        return (f"about {mem} of memory; " + (f"about {lo}" if lo == hi else f"{lo} to {hi}")
                + f" of imagining at up to {self.rate:,.0f} imagined robot-seconds a second")


def _count(n: int, one: str, many: str) -> str:
    return f"{n:,} {one if n == 1 else many}"


def estimate(backend: str, configs, runs: int = 1, workers: int = 1, *, max_seconds: float = 300.0,
             batched: bool = False, steps: int = STEPS, threads: int | None = None,
             on: str | None = None, devices: int = 1, ncores: int | None = None,
             subject: str | None = None) -> Need:
    """The memory and time of `runs` runs of each (generations, population) in `configs`.

    backend: "cpu", "mjx" or "warp" (resolved: not "auto"); workers: runs in parallel processes
    (the cpu pool of `trials`); batched: the mjx backend advances every run together (all their
    robots alive at once); max_seconds: each run's cap (one move a real second); steps: physics steps
    an imagined second (Physics.steps_per_frame x 50); threads: the cpu backend's rollout threads a
    run (default all cores); on: the platform (default: jax's, imported only for mjx and warp)."""
    configs = [(int(g), int(p)) for g, p in configs]
    if backend not in ("cpu", "mjx", "warp", "fused"):
        raise ValueError(f"unknown backend {backend!r}")
    if not configs or runs < 1 or workers < 1:
        raise ValueError("a request needs a config, a run and a worker")
    if on is None:
        on = "cpu" if backend == "cpu" else platform()
    total_runs = runs * len(configs)
    top = max(p for _, p in configs)
    at_once = min(workers, total_runs)
    if batched:
        robots = runs * sum(p for _, p in configs)
        pool = 0
    else:
        robots = top * at_once
        pool = at_once if workers > 1 and total_runs > 1 else 0  # the parent runs them itself otherwise
    robot_bytes = robots * bytes_per_robot(backend, steps)
    if backend == "cpu":
        robot_bytes += at_once * (threads or cores()) * CPU_BYTES_PER_THREAD
    on_device = backend != "cpu" and on != "cpu"
    parts = {"robots": robot_bytes, "processes": pool * PROCESS_BYTES,
             "runs": total_runs * RUN_BYTES if total_runs > 1 else 0}
    host = parts["processes"] + parts["runs"] + (0 if on_device else robot_bytes)
    why = max(parts, key=parts.get)
    plural = True
    if why == "processes":
        what = f"{_count(pool, 'worker process', 'worker processes')} with p up to {top:,}"
    elif why == "runs":
        what = _count(total_runs, "run", "runs")
    elif batched and total_runs > 1:
        what = f"{robots:,} imagined robots at once ({total_runs:,} runs advanced together)"
    elif at_once > 1:
        what = f"{robots:,} imagined robots at once ({at_once} runs of p = {top:,} in parallel)"
    else:
        what, plural = f"p = {top:,}", False
    if subject is not None:
        what, plural = subject, False
    if total_runs == 1:
        work_what = f"g = {configs[0][0]:,} with p = {configs[0][1]:,}"
    else:
        work_what = f"{total_runs:,} runs of g x p up to {max(g * p for g, p in configs):,}"
    isps, source = rate(backend, on, ncores, devices)
    scale = steps / STEPS  # a robot-second costs its steps
    moves = max(1, math.ceil(max_seconds))
    work = runs * sum(g * p * scale + MOVE_OVERHEAD for g, p in configs)
    phrase = "its first move alone" if total_runs == 1 else "one move a run"
    return Need(backend, on, what, plural, work_what, phrase, robots, int(host), int(robot_bytes if on_device else 0), why,
                work / isps, work * moves / isps, isps, source)


def check(need: Need, free: int | None = None, device_free: int | None = None) -> Need:
    """Raises InputError with one line when `need` cannot fit the free memory (default: this
    machine's, and its accelerator's for the mjx and warp backends there) or may not end within
    MAX_SECONDS (its upper end, seconds_max); returns `need` with the free memory filled in."""
    if free is None:
        free = free_memory()
    if device_free is None and need.device_bytes:
        device_free = device_free_memory()
    verb = "need" if need.plural else "needs"
    if need.device_bytes and device_free is not None and need.device_bytes > device_free:
        raise InputError(f"{need.subject} {verb} about {size(need.device_bytes)} of {need.platform} "
                         f"memory on the {need.backend} backend; the device has {size(device_free)} "
                         f"free")
    if free is not None and need.host_bytes > free:
        raise InputError(f"{need.subject} {verb} about {size(need.host_bytes)} on the {need.backend} "
                         f"backend; this machine has {size(free)} free")
    if need.seconds_max > MAX_SECONDS:
        raise InputError(
            f"{need.work} may take up to {duration(need.seconds_max)} on the {need.backend} backend "
            f"(at least {duration(need.seconds_min)}, {need.runs_phrase}; at the fastest measured "
            f"{need.rate_source}); the limit is {duration(MAX_SECONDS)}")
    return need._replace(free=free, device_free=device_free)


def check_request(backend: str, population: int, generations: int, trials: int = 1, workers: int = 1,
                  **options) -> Need:
    """check(estimate(...)) of `trials` runs of one config: what `plan` calls before any work, e.g.
    resources.check_request(backend, config.population, config.generations,
    max_seconds=config.max_seconds, steps=config.imagined_physics.steps_per_frame * 50).
    Options: estimate's keywords, and free / device_free for check."""
    free, device_free = options.pop("free", None), options.pop("device_free", None)
    return check(estimate(backend, [(generations, population)], trials, workers, **options),
                 free, device_free)

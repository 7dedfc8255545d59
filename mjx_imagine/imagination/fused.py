"""The fused backend: the whole population's imagined second as one Warp kernel launch (one thread a
robot, physics/fused/kernel.py), on a CUDA GPU where Warp finds one, else on Warp's CPU device.

    fused = Fused(model)                      # refuses a model outside the planar subset (one line)
    qpos, flagged, frames = fused.imagine(state, rates)

`population` is the same launch as a JAX function (Warp's jax_kernel, an XLA custom call), so that
the planning cycle stays one jitted program of g launches and the search's array work
(planning/cycle.py). Warp compiles the kernel once per robot structure and keeps the binary in its
kernel cache (~/.cache/warp), so a course, gravity or friction costs no compile.
"""

from __future__ import annotations

import concurrent.futures
import os

import mujoco
import numpy as np

from mjx_imagine import world
from mjx_imagine.errors import InputError
from mjx_imagine.physics.fused import kernel as fkernel
from mjx_imagine.physics.fused import model as fmodel

CPU_SLICE_MIN = 16  # robots a CPU thread's launch takes at least: fewer cost more in the launch than they gain
# Threads a robot on a GPU, by population: (up to p, lanes), else one. Below the card's fill a
# robot's serial chain of steps bounds a launch, and lanes sharing its pair tests and constraint rows
# shorten it; past the fill every lane repeats the serial part and costs throughput. On an H100,
# 2026-12-22, a second on rectangles (docs/fused.md): at p = 32 9.0 ms with 8 lanes, 18.1 with one;
# the fastest at p = 1,024 4 lanes (12.0 ms), at 2,048 2 (15.5 ms), at 4,096 one (18.6 ms). An H200
# with a later kernel, 2026-12-25: 8 at 32, 4 at 1,024, at 4,096 two 6 % ahead of one, one at 16,384
# (results/benchmarks/h200-2026-12-25/check/lanes.log).
# (Warp's CPU device runs a block's lanes one after another: one lane a robot there.)
GPU_LANES = ((512, 8), (1024, 4), (2048, 2))
# The Newton solver's tolerance at least this: float32 resolves no smaller improvement (MuJoCo's 1e-8
# is a float64 figure), and the iterations past it cost a fifth of a second's time on an H100 and
# ranked the same (Spearman 0.999999 against the cpu backend on 1,024 rectangles candidates either
# way, 2026-12-22, docs/fused.md).
FLOAT32_TOLERANCE = 1e-5


def warp_device():
    """Warp's device for the kernel: the first CUDA device, else the CPU."""
    import warp as wp

    # Warp's native start-up writes "Could not find or load the NVIDIA CUDA driver" to stderr on
    # every machine without a GPU, where the fused backend runs on Warp's CPU device by design.
    err = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(err, 2)
        os.close(err)
    return wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")


def check(model: mujoco.MjModel) -> None:
    """Raises InputError when the fused backend cannot run `model` (one line naming why), before
    any Warp work: what a command checks before it writes anything."""
    try:
        fmodel.read(model)
    except fmodel.NotPlanar as e:
        raise InputError(f"the fused backend cannot run this model: {e}") from None

class Fused:
    """One imagination's fused kernel and its run-time data (world geoms, pair parameters, options)."""

    def __init__(self, model: mujoco.MjModel, lanes: int | None = None, **kernel_options):
        """lanes: threads a robot (default: lanes_for's rule); kernel_options: kernel.build's
        fast_math and max_registers (default: fast_math on a GPU, where it cut a second's wall by a
        quarter and ranked as well: an H200, 2026-12-22, benchmarks/RESULTS.md; on Warp's CPU device
        it gains nothing)."""
        import warp as wp

        wp.config.log_level = wp.LOG_ERROR  # no banner when Warp starts, nor its "no CUDA driver" on a CPU
        try:
            self.planar = fmodel.read(model)
        except fmodel.NotPlanar as e:
            raise InputError(f"the fused backend cannot run this model: {e}") from None
        self.device = warp_device()
        self.block_dim = fkernel.BLOCK_DIM
        self.threads = os.cpu_count() or 1  # Warp's CPU device: launches in parallel, a slice each
        self.kernel_options = {"fast_math": self.device.is_cuda} | kernel_options
        self.lanes = lanes
        self._built: dict = {}  # (lanes, block_dim) -> fkernel.Kernels of this structure
        self._jax: dict = {}  # (lanes, block_dim) -> the rollout as a JAX function
        self._scratch: dict = {}
        self._put()

    def _put(self) -> None:
        import warp as wp

        p = self.planar
        self.robot = wp.array(p.robot.astype(np.float32), device=self.device)
        self.world = wp.array(p.world.astype(np.float32), device=self.device)
        self.pair = wp.array(p.pair.astype(np.float32), device=self.device)
        self.opt = wp.array(self.options(), device=self.device)
        self.no_clocks = wp.empty((1, len(fkernel.CLOCKS)), dtype=wp.int64, device=self.device)  # (a plain build's)

    def options(self) -> np.ndarray:
        """The kernel's run-time options for this model, the solver's tolerance floored for float32."""
        opt = fkernel.options(self.planar)
        opt[fkernel.TOLERANCE] = max(opt[fkernel.TOLERANCE], FLOAT32_TOLERANCE)
        return opt

    def refresh(self, model: mujoco.MjModel) -> None:
        """The run-time data again after the model's gravity, friction or geoms changed (no compile
        unless its structure changed)."""
        self.planar = fmodel.read(model)
        self._built, self._jax = {}, {}  # (built again only if the structure changed: build's cache)
        self._put()

    @property
    def on_gpu(self) -> bool:
        return self.device.is_cuda

    def lanes_for(self, p: int) -> int:
        """Threads a robot for a launch over p robots."""
        if self.lanes is not None:
            return self.lanes
        if not self.device.is_cuda:
            return 1
        return next((lanes for up_to, lanes in GPU_LANES if p <= up_to), 1)

    def kernels(self, p: int) -> fkernel.Kernels:
        """The kernels a launch over p robots runs (built once per structure and lanes)."""
        key = self.lanes_for(p), self.block_dim  # (a shared build is built for its blocks)
        if key not in self._built:
            self._built[key] = fkernel.build(self.planar, lanes=key[0], cuda=self.device.is_cuda,
                                             block_dim=self.block_dim, **self.kernel_options)
        return self._built[key]

    def imagine(self, state: world.State, rates: np.ndarray, record: bool = False,
                steps_per_frame: int = 1, iterations: int | None = None, ls_iterations: int | None = None):
        """rates: (p, nu) held for one second from state -> (qpos (p, nq), flagged (p,), frames
        (p, 50, nq) or None), float64 numpy."""
        qpos, _, _, code, frames = self.run(state, rates, record, steps_per_frame, iterations, ls_iterations)
        return qpos, code != fkernel.OK, frames

    def run(self, state: world.State, rates: np.ndarray, record: bool = False, steps_per_frame: int = 1,
            iterations: int | None = None, ls_iterations: int | None = None):
        """Every output of one launch: (qpos, qvel, qacc_warmstart (p, nv), code (p,), frames or
        None), float64 numpy. On Warp's CPU device the population is cut into one slice a core, each
        launched from its own thread (a CPU launch runs on the calling thread, outside the GIL)."""
        rates = np.asarray(rates, np.float32)
        kernels = self.kernels(len(rates))  # (built here, not in the slices' threads)
        # (Warp's CPU device keeps one shared-memory arena for the blocks of lanes: one launch at a time.)
        if self.device.is_cuda or len(rates) < 2 * CPU_SLICE_MIN or kernels.lanes > 1:
            return self._launch(kernels, state, rates, record, steps_per_frame, iterations, ls_iterations)
        n = min(self.threads, len(rates) // CPU_SLICE_MIN)
        parts = np.array_split(rates, n)
        with concurrent.futures.ThreadPoolExecutor(n) as pool:
            outs = list(pool.map(lambda r: self._launch(kernels, state, r, record, steps_per_frame, iterations,
                                                        ls_iterations), parts))
        joined = [np.concatenate([o[k] for o in outs]) for k in range(4)]
        return (*joined, np.concatenate([o[4] for o in outs]) if record else None)

    def profile(self, state: world.State, rates: np.ndarray, steps_per_frame: int = 1):
        """One launch of the clocks build of this launch's kernel: (qpos (p, nq), the plain build's
        bit for bit; clocks (p, len(fkernel.CLOCKS)) int64, each robot's cycles a stage and counts
        over its second (benchmarks/fused_profile.py; on Warp's CPU device, of its time-stamp counter))."""
        import warp as wp

        rates = np.asarray(rates, np.float32)
        p = len(rates)
        lanes = self.lanes_for(p)
        kernels = fkernel.build(self.planar, lanes=lanes, cuda=self.device.is_cuda, clocks=True,
                                block_dim=self.block_dim, **self.kernel_options)
        clocks = wp.zeros((p, len(fkernel.CLOCKS)), dtype=wp.int64, device=self.device)
        qpos, *_ = self._launch(kernels, state, rates, False, steps_per_frame, None, None, clocks)
        return qpos, clocks.numpy()

    def _launch(self, kernels, state, rates, record, steps_per_frame, iterations, ls_iterations, clocks=None):
        import warp as wp

        p, nv = len(rates), self.planar.nv
        d = self.device
        frames = 50
        out = [wp.empty((p, nv), dtype=wp.float32, device=d) for _ in range(3)]
        code = wp.empty(p, dtype=wp.int32, device=d)
        frames_out = wp.empty((p, frames, nv) if record else (1, 1, nv), dtype=wp.float32, device=d)
        # The rows' scratch (67 MB at p = 16,384) kept between a GPU's launches; on Warp's CPU device
        # the slices of a population launch at once from their threads, each its own.
        scratch = self._scratch.get((p, nv)) if d.is_cuda else None
        if scratch is None:
            scratch = [wp.empty(shape, dtype=wp.float32, device=d) for shape in fkernel.scratch_shapes(p, nv)]
            if d.is_cuda:
                self._scratch = {(p, nv): scratch}
        start = [wp.array(np.asarray(v, np.float32), device=d) for v in (state.qpos, state.qvel, state.qacc_warmstart)]
        fkernel.launch(kernels.rollout, kernels.lanes, p, d, block_dim=self.block_dim, inputs=[
            *start, wp.array(rates, device=d), self.robot, self.world, self.pair, self.opt,
            steps_per_frame, frames, iterations or self.planar.iterations,
            ls_iterations or self.planar.ls_iterations, int(record)],
            outputs=[*out, code, frames_out, *scratch, self.no_clocks if clocks is None else clocks])
        qpos, qvel, warm = (o.numpy().astype(np.float64) for o in out)
        return qpos, qvel, warm, code.numpy(), frames_out.numpy().astype(np.float64) if record else None

    def end_state(self, state: world.State, rates, steps_per_frame: int = 1):
        """(qpos, qvel, qacc_warmstart) one imagined robot ends in after holding rates (nu,) for a
        second from state (planning while moving's prediction)."""
        qpos, qvel, warm, _, _ = self._launch(self.kernels(1), state, np.asarray(rates, np.float32)[None], False,
                                              steps_per_frame, None, None)
        return qpos[0], qvel[0], warm[0]

    def _jax_rollout(self, p: int):
        """The rollout kernel a launch over p robots runs, as a JAX function."""
        import warp as wp

        key = self.lanes_for(p), self.block_dim
        if key not in self._jax:
            self._jax[key] = wp.jax_kernel(self.kernels(p).rollout, num_outputs=8, block_dim=self.block_dim)
        return self._jax[key]

    def population(self, args, rates, steps_per_frame: int):
        """The launch as a JAX function, for jitted programs: args = self.arguments(state);
        rates (p, nu) float32 -> (qpos (p, nv), code (p,) int32)."""
        qpos0, qvel0, warm0, robot, world_, pair, opt = args
        p, nv = rates.shape[0], self.planar.nv
        j_shape, r_shape = fkernel.scratch_shapes(p, nv)
        lanes = self.lanes_for(p)
        qpos, _, _, code, *_ = self._jax_rollout(p)(
            qpos0, qvel0, warm0, rates, robot, world_, pair, opt, steps_per_frame, 50, self.planar.iterations,
            self.planar.ls_iterations, 0, launch_dims=(p, lanes),
            output_dims={"qpos_out": (p, nv), "qvel_out": (p, nv), "warm_out": (p, nv), "code_out": p,
                         "frames_out": (1, 1, nv), "J": j_shape, "R": r_shape,
                         "clocks": (1, len(fkernel.CLOCKS))})
        return qpos, code

    def arguments(self, state: world.State):
        """The JAX arrays population() reads: the start state and the run-time data."""
        import jax.numpy as jnp

        return (jnp.asarray(state.qpos, jnp.float32), jnp.asarray(state.qvel, jnp.float32),
                jnp.asarray(state.qacc_warmstart, jnp.float32), jnp.asarray(self.planar.robot, jnp.float32),
                jnp.asarray(self.planar.world, jnp.float32),
                jnp.asarray(self.planar.pair, jnp.float32), jnp.asarray(self.options()))

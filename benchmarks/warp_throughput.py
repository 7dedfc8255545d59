"""The imagination on MJX's Warp implementation (MuJoCo Warp), beside the JAX one, in one run.

    python benchmarks/warp_throughput.py --terrains flat,rectangles --populations 4096,16384 --json out.json

Needs warp-lang (mujoco-mjx's `warp` extra) and, for speed, a CUDA GPU; it also runs on a CPU.
For each terrain and population: the same random rates held for one second from the settled start,
imagined by jit(vmap(scan(mjx.step))) with the model put with impl="warp" (the full course: MuJoCo
Warp has a broadphase, so no obstacle window), and by the mjx backend as the planner uses it
(imagine.Imagination: JAX, windowed, pair caps). Compile seconds (first call minus a steady call),
wall seconds per one-second imagination (median of --repeats), physics steps/s and ISPS.

Accuracy, so that speed is not bought with wrong answers: --check N candidates from two start
states (the settled start, and the robot set down among the course's obstacles at --check-x) are
ranked by each engine against the cpu backend (float64 C MuJoCo, the same timestep and solver
effort): Spearman, and the largest |dx| difference. The Warp rows skip the imagination's guards (the
JAX rows apply them); each row counts its non-finite robots (`nonfinite`). Warp's contact and
constraint buffers (--contacts per robot, --njmax rows) are checked for overflow after each call.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from rollout_throughput import _csv, header


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=_csv(str), default=["flat", "rectangles"])
    ap.add_argument("--populations", type=_csv(int), default=[1024, 4096, 16384])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--contacts", type=int, default=32, help="Warp contacts allocated per robot")
    ap.add_argument("--njmax", type=int, default=160, help="Warp constraint rows allocated per robot")
    ap.add_argument("--check", type=int, default=1000, help="candidates per start for the accuracy check (0: none)")
    ap.add_argument("--check-x", type=float, default=3.0, help="chassis x (m) of the second start")
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX rows")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    bad = [n for n in ("repeats", "contacts", "njmax") if getattr(args, n) < 1]
    bad += ["populations"] if not args.populations or min(args.populations) < 1 else []
    if bad or args.check < 0:
        ap.exit(2, f"warp_throughput: --{bad[0]} must be positive\n" if bad
                else "warp_throughput: --check must be 0 or more\n")

    import jax
    import mujoco

    from mjx_imagine import imagine, terrain, world

    mjx = world.import_mjx()
    if not mjx.warp.WARP_INSTALLED:
        ap.exit(2, "warp_throughput: warp-lang is not installed (pip install 'mujoco-mjx[warp]')\n")
    import warp

    device = header(jax, mujoco)
    print(f"warp {warp.__version__}", flush=True)
    rows = []
    for name in args.terrains:
        t = terrain.resolve(name)
        warp_im = WarpImagination(mjx, world.imagination_model(t), args.contacts, args.njmax)
        jax_im = None if args.no_jax else imagine.Imagination(t, backend="mjx")
        state = world.capture(world.start(warp_im.model))
        for p in args.populations:
            rates = np.random.default_rng(0).uniform(-6, 6, (p, 4))
            engines = [("warp", lambda r: warp_im.imagine(state, r))]
            if jax_im is not None:
                engines.append(("jax", lambda r: jax_im.imagine(state, r).dx))
            for engine, run in engines:
                row = {"terrain": name, "engine": engine, "device": device, "population": p,
                       "ngeom": int(warp_im.model.ngeom if engine == "warp" else jax_im.model.ngeom),
                       "timestep": warp_im.model.opt.timestep, "window": engine == "jax"}
                row |= timed(run, rates, args.repeats, p, warp_im.nstep)
                if engine == "warp":
                    row |= warp_im.usage()
                rows.append(row)
                print(json.dumps(row), flush=True)
        if args.check:
            for row in agreement(t, state, warp_im, jax_im, args.check, args.check_x, imagine, world):
                rows.append(row | {"terrain": name, "device": device})
                print(json.dumps(rows[-1]), flush=True)
    print_table(rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device, "warp": warp.__version__, "rows": rows}, f, indent=1)


class WarpImagination:
    """p robots for one second on MuJoCo Warp: jit(vmap(scan(mjx.step))), the start state shared."""

    def __init__(self, mjx, model, contacts: int, njmax: int):
        from mjx_imagine import constants, imagine

        self.mjx, self.model, self.contacts, self.njmax = mjx, model, contacts, njmax
        self.mx = mjx.put_model(model, impl="warp")
        self.nstep = round(constants.MOVE_SECONDS / model.opt.timestep)
        self.offset = imagine.chassis_offset(model)
        self._programs = {}  # population -> (data template, jitted rollout)
        self._last = None

    def _program(self, p):
        if p not in self._programs:
            import jax

            mjx, mx, nstep = self.mjx, self.mx, self.nstep
            # naconmax counts contacts over every world of the batch.
            template = mjx.make_data(self.model, impl="warp", naconmax=p * self.contacts, njmax=self.njmax)

            def one(d0, rates):
                def body(d, _):
                    return mjx.step(mx, d), None
                d, _ = jax.lax.scan(body, d0.replace(ctrl=rates), None, length=nstep)
                return d.qpos, d._impl.nacon, d._impl.nefc

            self._programs[p] = (template, jax.jit(jax.vmap(one, in_axes=(None, 0))))
        return self._programs[p]

    def imagine(self, state, rates) -> np.ndarray:
        """rates: (p, 4) -> chassis dx (p,)."""
        import jax.numpy as jnp

        template, run = self._program(len(rates))
        dtype = template.qpos.dtype
        d0 = template.replace(qpos=jnp.asarray(state.qpos, dtype), qvel=jnp.asarray(state.qvel, dtype),
                              qacc_warmstart=jnp.asarray(state.qacc_warmstart, dtype))
        qpos, nacon, nefc = run(d0, jnp.asarray(rates, dtype))
        self._last = (len(rates), np.asarray(nacon), np.asarray(nefc))
        return np.asarray(qpos, np.float64)[:, 0] - state.qpos[0]

    def usage(self) -> dict:
        """The last call's buffer use: contacts over the batch, constraint rows per robot."""
        p, nacon, nefc = self._last
        return {"contacts_max": int(np.max(nacon)), "contacts_alloc": p * self.contacts,
                "nefc_max": int(np.max(nefc)), "njmax": self.njmax,
                "overflow": bool(np.max(nacon) >= p * self.contacts or np.max(nefc) >= self.njmax)}


def timed(run, rates, repeats, p, nstep) -> dict:
    t0 = time.perf_counter()
    dx = run(rates)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(rates)
        walls.append(time.perf_counter() - t0)
    wall = statistics.median(walls)
    return {"compile_s": max(0.0, first - wall), "wall_s": wall, "steps_per_s": p * nstep / wall,
            "isps": p / wall, "nonfinite": int(np.sum(~np.isfinite(dx)))}


def agreement(t, settled, warp_im, jax_im, n, x, imagine, world):
    """Rank agreement with the cpu backend from the settled start and from a start at chassis x."""
    from scipy import stats

    cpu = imagine.Imagination(t, backend="cpu")
    dropped = world.start(warp_im.model, x - warp_im.offset[0], world.drop_lift(t, x))
    starts = {"start": settled, f"x={x:g}": world.capture(dropped)}
    rates = np.random.default_rng(1).uniform(-6, 6, (n, 4))
    for label, state in starts.items():
        ref = cpu.imagine(state, rates).dx
        engines = {"warp": warp_im.imagine(state, rates)}
        if jax_im is not None:
            engines["jax"] = jax_im.imagine(state, rates).dx
        for engine, dx in engines.items():
            ok = np.isfinite(dx) & np.isfinite(ref)
            yield {"check": label, "engine": engine, "candidates": n,
                   "spearman": float(stats.spearmanr(dx[ok], ref[ok]).statistic),
                   "max_abs_dx_err": float(np.max(np.abs(dx[ok] - ref[ok]))), "nonfinite": int(np.sum(~ok)),
                   "best_regret": float(ref[ok].max() - ref[ok][np.argmax(dx[ok])])}
    cpu.close()


def print_table(rows):
    print()
    print(f"{'terrain':11} {'engine':6} {'p':>6} {'compile s':>9} {'wall s':>8} {'steps/s':>9} {'ISPS':>9} "
          f"{'contacts':>9} {'nefc':>5} overflow")
    for r in rows:
        if "isps" in r:
            c = f"{r['contacts_max']}/{r['contacts_alloc']}" if "contacts_max" in r else "-"
            print(f"{r['terrain']:11} {r['engine']:6} {r['population']:>6} {r['compile_s']:>9.1f} "
                  f"{r['wall_s']:>8.3f} {r['steps_per_s']:>9.3g} {r['isps']:>9.0f} {c:>9} "
                  f"{r.get('nefc_max', '-'):>5} {r.get('overflow', '-')}")
    print()
    print(f"{'terrain':11} {'start':8} {'engine':6} {'n':>5} {'Spearman':>8} {'max|dx err| m':>13} {'regret m':>8}")
    for r in rows:
        if "spearman" in r:
            print(f"{r['terrain']:11} {r['check']:8} {r['engine']:6} {r['candidates']:>5} {r['spearman']:>8.4f} "
                  f"{r['max_abs_dx_err']:>13.4f} {r['best_regret']:>8.4f}")


if __name__ == "__main__":
    main()

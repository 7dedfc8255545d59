"""The imagined population sharded over several devices: 4 fake CPU devices in a subprocess (the XLA
flag must be set before JAX starts, so it cannot run in this process)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

# The whole module is left to `-m slow`: its one subprocess compiles every program for 1 and for 4
# devices (97 s of the suite on 2 cores), for a feature of multi-GPU hosts.
pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent("""
    import json
    import jax, jax.numpy as jnp
    from mjx_imagine import terrain
    from mjx_imagine.planning import batched as episodes
    from mjx_imagine.imagination import imagine
    from mjx_imagine.imagination import kernel
    from mjx_imagine.config import PlanConfig
    from mjx_imagine.planning.cycle import plan_cycle
    from mjx_imagine.planning.episode import run_episode
    from mjx_imagine import world
    t = terrain.generate("flat", 0, length=3.0)
    state = world.capture(world.start(world.imagination_model(t)))
    out = {"devices": len(jax.devices())}
    for n in (1, 4):
        im = imagine.Imagination(t, backend="mjx", devices=n)
        # p = 6 is not a multiple of 4 devices: padded inside, exactly 6 fitness values out.
        c = plan_cycle(im, state, jax.random.key(0), "de", 2, 6)
        hlo = kernel.imagine_population.lower(im.mx, im.start(state), im.place(jnp.zeros((6, 4))),
                                             im.steps_per_frame, im.options, False, im.sharding).as_text()
        out[n] = {"rates": c.rates.tolist(), "fitness": c.fitness,
                  "first_fitness": c.first_fitness.tolist(), "devices": im.devices,
                  "mesh": 0 if im.sharding is None else im.sharding.mesh.size,
                  "sharded_hlo": ('"population"=4' in hlo and "sharding_constraint" in hlo)}
    # Stacked episodes: 2 x 6 robots on one axis split over the 4 devices, against one by one.
    jobs = [(t, PlanConfig(algo="de", generations=2, population=6, backend="mjx",
                                   max_seconds=1, seed=k)) for k in (0, 1)]
    one = [run_episode(t, c, imagination=imagine.Imagination(t, backend="mjx", devices=1))
           for t, c in jobs]
    stacked = episodes.run_batched(jobs, devices=4)
    out["stacked"] = {"devices": [r["devices"] for r in stacked],
                      "dx": [[r["moves"][0]["real_dx"] for r in rs] for rs in (one, stacked)]}
    print(json.dumps(out))
""")

TOLERANCE = 1e-4  # m: the same float32 program, partitioned differently


@pytest.fixture(scope="module")
def result():
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")  # the suite's flags kept
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_four_devices_match_one(result):
    assert result["devices"] == 4
    one, four = result["1"], result["4"]
    assert four["rates"] == pytest.approx(one["rates"], abs=TOLERANCE)
    assert four["fitness"] == pytest.approx(one["fitness"], abs=TOLERANCE)
    assert four["first_fitness"] == pytest.approx(one["first_fitness"], abs=TOLERANCE)
    assert (one["devices"], one["mesh"]) == (1, 0) and (four["devices"], four["mesh"]) == (4, 4)
    assert four["sharded_hlo"] and not one["sharded_hlo"]


def test_stacked_episodes_over_four_devices(result):
    s = result["stacked"]
    assert s["devices"] == [4, 4]
    assert s["dx"][1] == pytest.approx(s["dx"][0], abs=TOLERANCE)


def test_population_not_a_multiple_of_devices(result):
    assert len(result["4"]["first_fitness"]) == 6

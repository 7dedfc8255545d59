"""--backend auto's rule (imagination/cost.py), without a GPU: the platform and the core count are
given to it."""

import json
import os

import pytest

from mjx_imagine.imagination import cost
from mjx_imagine.imagination.imagine import resolve_backend


@pytest.mark.parametrize("backend, population, cores, measured", [
    # ../shared/measurements/h100-2026-12-21/cpu16.json: the cpu backend on 16 threads
    ("cpu", 32, 16, 0.0097), ("cpu", 256, 16, 0.037), ("cpu", 4096, 16, 0.612),
    # cycle_default.json there: mjx on the H100
    ("mjx", 4096, 16, 0.146), ("mjx", 16384, 16, 0.247),
])
def test_the_rule_gives_back_the_measured_seconds_of_an_imagination(backend, population, cores, measured):
    # One planned move of one generation, the compile taken out: one imagination's wall seconds.
    compile_s = cost.CPU_COMPILE if backend == "cpu" else cost.MJX_COMPILE
    got = cost.seconds(backend, population, 1, 1, cores) - compile_s
    assert got == pytest.approx(measured, rel=0.2)


def test_auto_takes_the_cpu_backend_at_small_populations_on_the_h100s_host():
    # The quick start (p = 32, g = 4) on 16 cores: 15 moves cost the cpu backend under 2 s and mjx
    # its 30 s compile first.
    assert cost.choose(32, 4, platform="gpu", cores=16) == "cpu"
    assert cost.seconds("cpu", 32, 4, 15, 16) < 2 < 30 < cost.seconds("mjx", 32, 4, 15, 16)
    assert cost.choose(16384, 4, platform="gpu", cores=16) == "mjx"


def test_a_warm_cache_and_fewer_cores_favour_mjx_a_longer_run_too():
    p = 2048
    assert cost.choose(p, 4, platform="gpu", cores=16, cached=False) == "cpu"
    assert cost.choose(p, 4, platform="gpu", cores=16, cached=True) == "mjx"
    assert cost.choose(p, 4, platform="gpu", cores=64, cached=True) == "cpu"
    assert cost.choose(p, 4, platform="gpu", cores=4) == "mjx"
    assert cost.choose(p, 4, moves=1, platform="gpu", cores=4) == "cpu"  # the compile outweighs one move
    assert cost.choose(p, 4, moves=300, platform="gpu", cores=16) == "mjx"


@pytest.mark.parametrize("population, measured", [
    # results/benchmarks/h100-2026-12-22-lanes/ (episodes/cycle.log, near/printed.txt): the fused
    # backend on an H100
    (30, 0.0125), (4096, 0.0182), (65536, 0.107), (262144, 0.420)])
def test_the_fused_figures_come_back_and_it_wins_where_the_gpu_is_busy(population, measured):
    got = cost.seconds("fused", population, 1, 1, 16) - cost.FUSED_COMPILE
    assert got == pytest.approx(measured, rel=0.2)
    pick = cost.choose(population, 4, platform="gpu", cores=16, fused=True)
    assert pick == ("cpu" if population <= 1024 else "fused")
    # Never when it cannot run.
    assert cost.choose(population, 4, platform="gpu", cores=16, fused=False) != "fused"


def test_the_fused_backends_cpu_figures_are_the_cpu_backends_over_its_speedup():
    # results/benchmarks/cpu_fused_throughput.*: 3.0x to 3.7x the cpu backend on the same cores.
    for p, cores in ((256, 2), (4096, 16)):
        cpu = cost.seconds("cpu", p, 1, 1, cores) - cost.CPU_COMPILE - cost.CPU_CALL
        fused = cost.seconds("fused", p, 1, 1, cores, platform="cpu") - cost.FUSED_CPU_COMPILE - cost.CPU_CALL
        assert fused == pytest.approx(cpu / cost.FUSED_CPU_SPEEDUP)
    # A warm cache does not lower its compile: the rule cannot see Warp's kernel cache.
    assert cost.seconds("fused", 32, 4, 15, 2, cached=True, platform="cpu") == \
        cost.seconds("fused", 32, 4, 15, 2, cached=False, platform="cpu")


@pytest.mark.parametrize("population, cores, pick", [
    (1, 2, "cpu"), (32, 2, "cpu"), (256, 2, "cpu"), (1024, 2, "fused"), (65536, 2, "fused"),
    (1024, 16, "cpu"), (4096, 16, "fused")])
def test_without_an_accelerator_auto_is_the_cpu_backend_or_fused_where_it_pays(population, cores, pick):
    # Without warp-lang the cpu backend, whatever the cache holds; with it the fused backend on
    # Warp's CPU device once its kernel's 3x pays for its compile over the run (p = 398 on 2 cores,
    # 3,180 on 16), never mjx.
    assert cost.choose(population, 4, platform="cpu", cores=cores, cached=True) == "cpu"
    assert cost.choose(population, 4, platform="cpu", cores=cores, fused=True) == pick
    import importlib.util

    installed = importlib.util.find_spec("warp") is not None
    assert resolve_backend("auto", population, platform="cpu", cores=cores) == (pick if installed else "cpu")


def test_resolve_backend_applies_the_rule_only_to_auto():
    import importlib.util

    large = "fused" if importlib.util.find_spec("warp") else "mjx"  # fused where warp-lang is installed
    assert resolve_backend("auto", 32, 4, platform="gpu", cores=16) == "cpu"
    assert resolve_backend("auto", 16384, 4, platform="gpu", cores=16) == large
    # No population known (the library's Imagination(backend="auto")): an accelerator means mjx.
    assert resolve_backend("auto", platform="gpu") == "mjx"
    assert resolve_backend("mjx", 32, platform="gpu", cores=16) == "mjx"
    assert resolve_backend("cpu", 16384, platform="gpu", cores=1) == "cpu"
    with pytest.raises(ValueError):
        cost.seconds("warp", 32, 4, 15, 16)


def test_plan_gives_auto_its_population_and_generations(tmp_path, monkeypatch):
    # As on the H100's 16-core host: JAX sees a GPU. The quick start's p = 32 is the cpu backend's.
    import jax

    from mjx_imagine.cli import plan

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    for name in ("JAX_ENABLE_COMPILATION_CACHE", "JAX_COMPILATION_CACHE_DIR",
                 "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"):
        monkeypatch.setenv(name, os.environ.get(name, ""))  # plan's cache.configure writes them
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir)
    out = tmp_path / "run"
    assert plan.main(["--terrain", "flat", "-p", "32", "-g", "2", "--max-seconds", "1", "--quiet",
                      "--out", str(out)]) == 0
    assert json.loads((out / "run.json").read_text())["backend"] == "cpu"


def test_a_short_run_counts_its_own_moves(monkeypatch):
    # 2,048 robots on a 4-core GPU host: mjx (fused where warp-lang is installed) over 15 moves,
    # but a one-move run pays its compile for one move and stays on the cpu backend.
    import importlib.util

    import jax

    from mjx_imagine.imagination import imagine

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    large = "fused" if importlib.util.find_spec("warp") else "mjx"
    assert imagine.backend_for_run("auto", 2048, 4, 300.0) == large
    assert imagine.backend_for_run("auto", 2048, 4, 0.5) == "cpu"

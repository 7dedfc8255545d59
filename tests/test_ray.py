"""trials on Ray (--executor ray): the same records as the local pool, a real SIGTERM then a resume, a
failed run retried then recorded in errors.jsonl, a lost worker retried, and Ray missing or out of
reach. One real Ray instance (2 CPUs) serves the module; drivers join it with --address."""

import json
import logging
import os
import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import sweeps
from sweeps import lines, same_run

from mjx_imagine.cli.trials import main
from mjx_imagine.studies.trials import execute, grid, ray_executor

GRID = sweeps.GRID + ["--no-report"]


@pytest.fixture(scope="module")
def address():
    """A local Ray instance with 2 CPUs, started once for the module; its GCS address."""
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.ERROR,
             log_to_driver=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def test_ray_records_what_the_local_pool_records(tmp_path, address):
    # Locally in this process (the pool's records equal these: test_trials), on Ray 2 in flight.
    argv = GRID + ["--trials", "1"]
    assert main(argv + ["--out", str(tmp_path / "local")]) == 0
    assert main(argv + ["--out", str(tmp_path / "ray"), "--workers", "2", "--executor", "ray",
                        "--address", address]) == 0
    local = {r["key"]: r for r in lines(tmp_path / "local" / "trials.jsonl")}
    on_ray = {r["key"]: r for r in lines(tmp_path / "ray" / "trials.jsonl")}
    assert len(on_ray) == 4 and set(on_ray) == set(local)
    for key, row in local.items():
        assert same_run(on_ray[key]) == same_run(row)
        # The driver wrote each per-move file, the same as the worker process did locally.
        a, b = (json.loads((tmp_path / where / row["moves_file"]).read_text()) for where in ("ray", "local"))
        assert a["moves"] == b["moves"] and a["trial_key"] == key and a["xla_flags"] == b["xla_flags"]
    session = lines(tmp_path / "ray" / "sessions.jsonl")[0]
    assert session["executor"] == "ray" and session["cluster"] == {
        "address": address, "nodes": 1, "cpus": 2, "gpus": 0}
    assert session["threads_per_run"] == 1  # 2 CPUs shared by 2 runs in flight


@pytest.mark.slow  # 34 s on 2 cores; test_trials stops a local sweep part way and resumes it
def test_sigterm_to_the_driver_then_a_rerun_records_every_run_once(tmp_path, address):
    out = tmp_path / "sweep"
    argv = GRID + ["--trials", "2", "--workers", "2", "--out", str(out), "--executor", "ray",
                   "--address", address]
    code, err, before = sweeps.stop_after_first_row(argv, wait=120)
    assert code == 143, err
    assert "stopped:" in err and "rerun the same command" in err
    assert 1 <= len(before) < 8
    assert main(argv) == 0
    sweeps.assert_every_run_once(out / "trials.jsonl", before, sweeps.expected_keys(2))


def test_a_failing_run_is_retried_then_recorded_in_errors_and_the_rest_finish(
        tmp_path, address, monkeypatch, capsys):
    out = tmp_path / "sweep"
    argv = GRID + ["--trials", "2", "--workers", "2", "--out", str(out), "--executor", "ray",
                   "--address", address, "--retries", "1"]
    damaged = grid.terrain_path(out, "flat", 1)
    make_terrains = grid.make_terrains

    def make_then_damage(out_, sweep):
        # Trial 1's terrain file is cut short after the driver checked it: every run of trial 1
        # raises inside its Ray task, as a file damaged on its way would make it.
        make_terrains(out_, sweep)
        damaged.write_text(damaged.read_text()[:40])

    monkeypatch.setattr(grid, "make_terrains", make_then_damage)
    assert main(argv) == 1  # some runs failed
    err = capsys.readouterr().err
    recorded = {r["key"] for r in lines(out / "trials.jsonl")}
    assert recorded == {f"{c}/flat/0/{a}" for c in ("2x2", "3x2") for a in ("random", "de")}
    errors = lines(out / "errors.jsonl")
    assert {e["key"] for e in errors} == {f"{c}/flat/1/{a}" for c in ("2x2", "3x2")
                                          for a in ("random", "de")}
    for e in errors:
        assert len(e["attempts"]) == 2  # tried, then tried again once (--retries 1)
        assert all("TerrainError" in a["error"] and "not valid JSON" in a["error"]
                   for a in e["attempts"])
        assert e["error"].startswith("ray::_run()") and "File" in e["error"] and e["session"]
        assert "\x1b" not in e["error"] and e["error"].strip().endswith("(char 39)")
        assert f"{e['key']}: attempt 1 failed" in err
        assert f"{e['key']}: failed 2 times" in err
    # The file mended, a rerun runs the four failed runs and nothing else.
    monkeypatch.setattr(grid, "make_terrains", make_terrains)
    damaged.unlink()
    assert main(argv) == 0
    keys = [r["key"] for r in lines(out / "trials.jsonl")]
    assert len(keys) == len(set(keys)) == 8


@pytest.mark.slow  # compiles the stacked MJX programs twice, locally and in a Ray worker
def test_an_mjx_shard_on_ray_records_what_the_local_batched_runner_records(tmp_path, address):
    argv = ["--configs", "1x2", "--terrains", "flat", "--algos", "random", "--length", "1.2",
            "--max-seconds", "3", "--backend", "mjx", "--trials", "2", "--no-report"]
    assert main(argv + ["--out", str(tmp_path / "local")]) == 0
    # One shard: both episodes on one stacked axis, as locally (the same sizes, the same float32 sums).
    assert main(argv + ["--out", str(tmp_path / "ray"), "--executor", "ray", "--address", address]) == 0
    local = {r["key"]: r for r in lines(tmp_path / "local" / "trials.jsonl")}
    on_ray = {r["key"]: r for r in lines(tmp_path / "ray" / "trials.jsonl")}
    assert set(on_ray) == set(local) == {"1x2/flat/0/random", "1x2/flat/1/random"}
    for key, row in local.items():
        assert same_run(on_ray[key]) == same_run(row)
        assert "stacked: 2 episodes" in on_ray[key]["device"]


def test_a_failing_mjx_shard_is_retried_whole_then_its_runs_recorded_in_errors(
        tmp_path, address, monkeypatch, capsys):
    # The mjx backend's batched shard (one streaming task for all its runs) fails before it compiles
    # anything: its terrain file is damaged after the driver checked it.
    out = tmp_path / "sweep"
    argv = ["--configs", "1x2", "--terrains", "flat", "--algos", "random,de", "--length", "1.2",
            "--max-seconds", "3", "--backend", "mjx", "--trials", "1", "--no-report", "--out",
            str(out), "--executor", "ray", "--address", address, "--retries", "2"]
    make_terrains = grid.make_terrains

    def make_then_damage(out_, sweep):
        make_terrains(out_, sweep)
        grid.terrain_path(out, "flat", 0).write_text("{")

    monkeypatch.setattr(grid, "make_terrains", make_then_damage)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "2 runs (1x2/flat/0/random, ...): attempt 1 failed" in err
    assert "2 runs (1x2/flat/0/random, ...): attempt 2 failed" in err
    errors = lines(out / "errors.jsonl")
    assert sorted(e["key"] for e in errors) == ["1x2/flat/0/de", "1x2/flat/0/random"]
    for e in errors:
        assert len(e["attempts"]) == 3 and e["error"].startswith("ray::_run_shard()")
        assert all("not valid JSON" in a["error"] and a["node"] for a in e["attempts"])
    assert not (out / "trials.jsonl").exists()  # nothing recorded


def _ray_workers_running(function: str) -> list[int]:
    """The pids of Ray workers executing `function` (Ray titles them ray::<function>)."""
    pids = []
    for entry in pathlib.Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if cmdline.startswith(f"ray::{function}".encode()):
                pids.append(int(entry.name))
    return pids


def test_a_lost_worker_is_retried_and_its_run_recorded(tmp_path, address):
    out = tmp_path / "sweep"
    sweep = grid.Sweep(((3, 2),), ("flat",), ("de",), 1, 0, 1.5, "cpu", 8.0, 0, False,
                       *_physics())
    grid.make_terrains(out, sweep)
    tasks = execute.make_tasks(out, sweep, sweep.runs(), None, 1, "s")
    cluster = ray_executor.connect(address)
    killed, retried, rows = [], [], []

    def kill_the_worker():  # SIGKILL, as a node's OOM killer or a lost node would end it
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline:
            for pid in _ray_workers_running("_run"):
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.01)

    killer = threading.Thread(target=kill_the_worker)
    killer.start()
    ray_executor.execute(tasks, "cpu", 1, False, rows.append, cluster, retries=1,
                         on_retry=lambda keys, n, failure: retried.append((keys, n, failure)))
    killer.join()
    assert killed and len(retried) == 1
    keys, attempt, failure = retried[0]
    assert keys == ["3x2/flat/0/de"] and attempt == 1
    assert failure["error"].startswith("WorkerCrashedError: The worker died unexpectedly")
    assert len(rows) == 1 and "error" not in rows[0] and rows[0]["key"] == "3x2/flat/0/de"


def _physics():
    from mjx_imagine.config import IMAGINED, REAL

    return REAL, IMAGINED


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("extra, says", [
    (["--executor", "ray", "--address", f"127.0.0.1:{_closed_port()}"], "cannot reach a Ray cluster"),
    (["--executor", "ray", "--address", "head:port"], "is not host:port or auto"),
    (["--address", "auto"], "--address is for --executor ray"),
    (["--retries", "3"], "--retries is for --executor ray"),
    (["--executor", "ray", "--retries", "-1"], "must be an integer >= 0"),
])
def test_bad_executor_flags_exit_2_with_one_line(tmp_path, capsys, extra, says):
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit) as e:
        main(GRID + ["--trials", "1", "--out", str(out), *extra])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err and "Traceback" not in err
    assert not out.exists()


def test_auto_pointing_at_a_stopped_cluster_exits_2_with_one_line(tmp_path):
    # RAY_ADDRESS (or the address file a `ray start` killed by a signal leaves) names a dead head. A
    # fresh process: this one may be connected to the module's instance, which `auto` would keep.
    port = _closed_port()
    out = tmp_path / "sweep"
    proc = subprocess.run(
        [sys.executable, "-m", "mjx_imagine.trials", *GRID, "--trials", "1", "--out", str(out),
         "--executor", "ray", "--address", "auto"],
        capture_output=True, text=True, timeout=60, env=dict(os.environ, RAY_ADDRESS=f"127.0.0.1:{port}"))
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "cannot reach a Ray cluster at auto (" in err
    assert f":{port}): Connection refused" in err  # Ray's lookup names this machine by its address
    assert not out.exists()


def test_executor_ray_without_ray_installed_exits_2_with_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as uninstalled
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit) as e:
        main(GRID + ["--trials", "1", "--out", str(out), "--executor", "ray"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs Ray" in err and "pip install" in err
    assert not out.exists()


def test_the_command_states_the_executors_retry_default():
    from mjx_imagine.cli import trials as trials_cli

    # Two constants, so that --help needs no import of the Ray executor; they must agree.
    assert trials_cli.RETRIES == ray_executor.RETRIES
    assert f"(default {ray_executor.RETRIES})" in " ".join(trials_cli.build_parser().format_help().split())

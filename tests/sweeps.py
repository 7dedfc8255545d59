"""What test_trials and test_ray share: the tiny grid, reading trials.jsonl, and a sweep stopped by
a real signal part-way."""

import json
import pathlib
import signal
import subprocess
import sys
import time

from mjx_imagine.studies.trials import store

# Short courses and tiny searches: every run takes well under a second on two CPU cores.
GRID = ["--configs", "2x2,3x2", "--terrains", "flat", "--algos", "random,de", "--length", "1.5",
        "--max-seconds", "8", "--backend", "cpu"]
RUN_ONLY = set(store.WALL_FIELDS)  # fields that depend on the machine or the session, not the run


def lines(path):
    return [json.loads(line) for line in pathlib.Path(path).read_text().splitlines()]


def same_run(row):
    return {k: v for k, v in row.items() if k not in RUN_ONLY}


def expected_keys(trials: int) -> set[str]:
    return {f"{c}/flat/{t}/{a}" for c in ("2x2", "3x2") for t in range(trials) for a in ("random", "de")}


def stop_after_first_row(argv, wait: float) -> tuple[int, str, dict]:
    """Starts `trials argv` as a command, sends it SIGTERM once trials.jsonl has a row (or after
    `wait` s); returns its exit status, its stderr and the rows it had recorded, by key."""
    log = pathlib.Path(argv[argv.index("--out") + 1]) / "trials.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "mjx_imagine.trials", *argv],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and log.read_text().count("\n") >= 1:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err, {r["key"]: r for r in lines(log)}


def assert_every_run_once(log, before: dict, keys: set[str]) -> dict:
    """After the rerun: each of `keys` recorded exactly once, the rows recorded before the stop kept
    as they were, over two sessions; returns the rows by key."""
    after = lines(log)
    assert sorted(r["key"] for r in after) == sorted(keys)
    after = {r["key"]: r for r in after}
    for key, row in before.items():
        assert after[key] == row
    assert len({r["session"] for r in after.values()}) == 2
    return after

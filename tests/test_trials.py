"""The trials command: a tiny grid end to end, kill-and-resume, the report's statistics, bad input."""

import csv
import hashlib
import json
import shutil

import numpy as np
import pytest
from scipy import stats
from sweeps import GRID, assert_every_run_once, expected_keys, lines, same_run, stop_after_first_row

from mjx_imagine import terrain
from mjx_imagine.cli.trials import main
from mjx_imagine.errors import InputError
from mjx_imagine.io import repair_jsonl_tail
from mjx_imagine.studies.trials import store

EXPECTED = expected_keys(2)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "sweep"
    assert main(GRID + ["--trials", "2", "--out", str(out)]) == 0
    return out


def test_tiny_grid_writes_every_run_once_and_the_report(tiny):
    rows = lines(tiny / "trials.jsonl")
    assert len(rows) == len(EXPECTED) and {r["key"] for r in rows} == EXPECTED
    for r in rows:
        assert r["backend"] == "cpu" and r["course_length"] == 1.5 and r["max_seconds"] == 8
        assert isinstance(r["finished"], bool) and r["moves"] >= 1
        if r["finished"]:
            assert r["real_seconds"] <= 8 and r["final_x"] > 1.5
        else:
            assert r["real_seconds"] == pytest.approx(8.0)
        record = json.loads((tiny / r["moves_file"]).read_text())
        assert record["trial_key"] == r["key"] and len(record["moves"]) == r["moves"]
        assert record["finished"] == r["finished"] and record["real_seconds"] == r["real_seconds"]
        assert (record["algo"], record["generations"], record["population"]) == (
            r["algo"], r["generations"], r["population"])
    for name in ("table.md", "table.csv", "stats.json", "report.md"):
        assert (tiny / name).stat().st_size > 0
    for name in ("fig5_pdf.png", "boxplots.png"):
        assert (tiny / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    spec = json.loads((tiny / "sweep.json").read_text())
    assert spec["configs"] == ["2x2", "3x2"] and spec["trials"] == 2 and spec["length"] == 1.5
    report = (tiny / "report.md").read_text()
    assert "0.378" in report and "2.13" in report and "fig5_pdf.png" in report


def test_table_is_the_mean_of_finished_runs_with_the_success_rate(tiny):
    rows = lines(tiny / "trials.jsonl")
    with open(tiny / "table.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for cell in table:
        runs = [r for r in rows if r["config"] == cell["config"] and r["algo"] == cell["algo"]]
        done = [r["real_seconds"] for r in runs if r["finished"]]
        assert int(cell["runs"]) == len(runs) == 2 and int(cell["finished"]) == len(done)
        assert float(cell["success_rate"]) == pytest.approx(len(done) / len(runs))
        if done:
            assert float(cell["mean_real_seconds"]) == pytest.approx(np.mean(done))
        else:
            assert cell["mean_real_seconds"] == ""
    md = (tiny / "table.md").read_text()
    assert md.count("| 2x2 | flat |") == 2 and md.count("| 3x2 | flat |") == 2


def test_every_search_of_a_trial_saw_the_same_terrain_file(tiny):
    rows = lines(tiny / "trials.jsonl")
    for trial in (0, 1):
        mine = [r for r in rows if r["trial"] == trial]
        assert len({r["terrain_file"] for r in mine}) == 1
        assert len({r["terrain_sha256"] for r in mine}) == 1
        assert {r["algo"] for r in mine} == {"random", "de"}
        path = tiny / mine[0]["terrain_file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == mine[0]["terrain_sha256"]
        assert terrain.load(path) == terrain.generate("flat", trial, length=1.5)
        for r in mine:
            record = json.loads((tiny / r["moves_file"]).read_text())
            assert record["terrain"] == f"flat-{trial}" and record["seed"] == trial
    assert len({r["terrain_file"] for r in rows}) == 2


def test_stats_equal_scipy_on_the_same_numbers(tiny):
    rows = lines(tiny / "trials.jsonl")
    s = json.loads((tiny / "stats.json").read_text())

    def times(algo, at_cap):
        return [r["real_seconds"] if r["finished"] else r["max_seconds"] for r in rows
                if r["algo"] == algo and (r["finished"] or at_cap)]

    for variant, at_cap in (("unfinished_at_cap", True), ("finished_only", False)):
        x, y = times("random", at_cap), times("de", at_cap)
        got = s["u_tests"][variant]["de"]
        want = stats.mannwhitneyu(x, y, alternative="greater")
        assert (got["n_random"], got["n_other"]) == (len(x), len(y))
        assert got["U"] == pytest.approx(want.statistic) and got["p"] == pytest.approx(want.pvalue)
    for algo in ("random", "de"):
        t = times(algo, False)
        d = s["completion_times"][algo]
        assert d["n"] == len(t) and d["runs"] == 4
        if len(t) > 2:
            assert d["skew"] == pytest.approx(stats.skew(t))
        assert d["unfinished"] == 4 - len(t)


def test_kill_part_way_then_resume_completes_without_duplicates(tmp_path, tiny):
    out = tmp_path / "sweep"
    argv = GRID + ["--trials", "4", "--out", str(out), "--no-report"]
    log = out / "trials.jsonl"
    code, err, before = stop_after_first_row(argv + ["--workers", "2"], wait=180)
    assert code != 0, err  # it was stopped, not done
    assert 1 <= len(before) < 16
    with open(log, "a") as f:  # a torn last line, as a crash mid-write would leave
        f.write('{"key": "2x2/flat/3/de", "finis')
    assert main(argv) == 0
    after = assert_every_run_once(log, before, expected_keys(4))
    # Same seeds, same runs: trials 0 and 1 match the uninterrupted tiny sweep, wall clocks aside.
    reference = {r["key"]: r for r in lines(tiny / "trials.jsonl")}
    for key, row in reference.items():
        assert same_run(after[key]) == same_run(row)
    # A rerun of a complete sweep runs nothing and records nothing.
    size = log.stat().st_size
    assert main(argv) == 0 and log.stat().st_size == size


def test_resuming_with_other_flags_is_refused(tiny, capsys):
    size = (tiny / "trials.jsonl").stat().st_size
    with pytest.raises(SystemExit) as e:
        main(GRID + ["--trials", "3", "--out", str(tiny)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "different sweep" in err and "trials" in err
    assert (tiny / "trials.jsonl").stat().st_size == size


def test_cpu_sweeps_resume_across_mjx_only_caps(tiny, tmp_path):
    # A cpu sweep recorded before the pair caps (16/24) resumes: C MuJoCo ignores MJX's caps.
    old = tmp_path / "old"
    shutil.copytree(tiny, old)
    spec = json.loads((old / "sweep.json").read_text())
    imagined = spec["physics"]["imagined"]
    imagined.pop("pair_caps", None)
    imagined.update(max_geom_pairs=16, max_contact_points=24)
    (old / "sweep.json").write_text(json.dumps(spec))
    size = (old / "trials.jsonl").stat().st_size
    assert main(GRID + ["--trials", "2", "--out", str(old)]) == 0
    assert (old / "trials.jsonl").stat().st_size == size  # nothing rerun
    # On the mjx backend the caps shape the imagination: another cap is another sweep.
    mjx = dict(spec, backend="mjx")
    (old / "sweep.json").write_text(json.dumps(mjx))
    wanted = json.loads(json.dumps(mjx))
    wanted["physics"]["imagined"]["max_contact_points"] = 8
    with pytest.raises(InputError, match="different sweep"):
        store.check_resume(old, wanted)


def test_read_runs_dedupes_and_skips_torn_lines(tmp_path):
    log = tmp_path / "trials.jsonl"
    a, b = {"key": "a", "v": 1}, {"key": "b", "v": 2}
    log.write_text("\n".join(json.dumps(x) for x in (a, b, {"key": "a", "v": 3})) + '\n{"key": "c"')
    runs, info = store.read_runs(log)
    assert runs == {"a": a, "b": b} and info["duplicates"] == 1 and info["unreadable"] == 1
    assert repair_jsonl_tail(log) == len('{"key": "c"')
    assert log.read_text().endswith('"v": 3}\n') and repair_jsonl_tail(log) == 0


def _row(config, terrain_kind, trial, algo, seconds, cap=20.0):
    g, p = config.split("x")
    return {"key": f"{config}/{terrain_kind}/{trial}/{algo}", "config": config,
            "generations": int(g), "population": int(p), "terrain": terrain_kind, "trial": trial,
            "algo": algo, "finished": seconds is not None,
            "real_seconds": cap if seconds is None else seconds, "max_seconds": cap,
            "wall_seconds": 1.0, "stuck_events": 0, "backend": "cpu", "course_length": 8.0}


def test_unfinished_runs_are_never_counted_as_finished(tmp_path):
    rng = np.random.default_rng(1)
    rows = []
    for trial in range(6):
        for algo in ("random", "de", "pso"):
            seconds = None if (algo == "pso" and trial < 3) else float(rng.uniform(5, 15))
            rows.append(_row("2x30", "flat", trial, algo, seconds))
    (tmp_path / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["report", str(tmp_path)]) == 0
    with open(tmp_path / "table.csv") as f:
        pso = next(c for c in csv.DictReader(f) if c["algo"] == "pso")
    done = [r["real_seconds"] for r in rows if r["algo"] == "pso" and r["finished"]]
    assert pso["finished"] == "3" and float(pso["success_rate"]) == pytest.approx(0.5)
    assert float(pso["mean_real_seconds"]) == pytest.approx(np.mean(done))
    assert float(pso["mean_real_seconds_at_cap"]) == pytest.approx(np.mean(done + [20.0] * 3))
    s = json.loads((tmp_path / "stats.json").read_text())
    assert s["finished"] == 15 and s["unfinished"] == 3
    assert s["completion_times"]["pso"]["n"] == 3 and s["completion_times"]["pso"]["unfinished"] == 3
    x = [r["real_seconds"] for r in rows if r["algo"] == "random"]
    at_cap = stats.mannwhitneyu(x, done + [20.0] * 3, alternative="greater")
    only = stats.mannwhitneyu(x, done, alternative="greater")
    assert s["u_tests"]["unfinished_at_cap"]["pso"]["p"] == pytest.approx(at_cap.pvalue)
    assert s["u_tests"]["finished_only"]["pso"]["p"] == pytest.approx(only.pvalue)
    assert s["u_tests"]["finished_only"]["pso"]["n_other"] == 3
    assert s["completion_times"]["pso"]["skew"] == pytest.approx(stats.skew(done))
    # The paper's cells: 2x30 on flat is one of them.
    assert s["u_tests"]["paper_cells_finished_only"]["pso"]["p"] == pytest.approx(only.pvalue)
    assert "3 of 18" not in (tmp_path / "report.md").read_text()  # 15 of 18 finished
    assert "15 of 18 runs finished" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("argv", [
    ["--configs", "3y5"],
    ["--configs", "0x5"],
    ["--configs", "2x2,2x2"],
    ["--terrains", "moon"],
    ["--algos", "cmaes"],
    ["--trials", "0"],
    ["--workers", "0"],
    ["--seed", "-1"],
    ["--backend", "tpu"],
    ["--max-seconds", "0"],
    ["--gravity", "-1"],
    ["--gravity", "500"],
    ["--length", "0.5"],
    ["--memory", "-2"],
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, argv):
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit) as e:
        main(["--out", str(out), *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err and "Traceback" not in err
    assert not out.exists()


def test_bad_folders_exit_2(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    for argv in (["--out", str(a_file)], ["--out", str(busy)], ["report", str(tmp_path / "none")]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert sorted(p.name for p in busy.iterdir()) == ["notes.txt"]


def test_a_folder_another_sweep_holds_exits_2(tmp_path, capsys):
    import fcntl

    out = tmp_path / "held"
    out.mkdir()
    with open(out / ".lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SystemExit) as e:
            main(GRID + ["--trials", "1", "--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another sweep is writing" in err
    assert sorted(p.name for p in out.iterdir()) == [".lock"]


def test_mjx_backend_advances_episodes_together(tmp_path):
    # Both trials on one stacked robot axis, one program compiled once.
    out = tmp_path / "mjx"
    grid = ["--configs", "1x2", "--terrains", "flat", "--algos", "random", "--length", "1.2",
            "--max-seconds", "3", "--backend", "mjx", "--trials", "2", "--no-report"]
    assert main(grid + ["--out", str(out)]) == 0
    rows = lines(out / "trials.jsonl")
    assert {r["key"] for r in rows} == {"1x2/flat/0/random", "1x2/flat/1/random"}
    assert all(r["backend"] == "mjx" and "stacked: 2 episodes" in r["device"] for r in rows)

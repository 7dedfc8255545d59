"""The edges a user of `python -m mjx_imagine.plan` meets (issue #31), through the command line as a
user runs it: a request too big for the machine, an output that cannot be written (a real path
under /proc), a folder holding an earlier run or something else, Ctrl-C (a real SIGINT) at start-up
and mid-run, --quiet and --help. Each asserts the exit status, the one line on stderr and what is
on disk afterwards. The cpu backend, tiny sizes."""

import gc
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import pytest

from mjx_imagine import terrain
from mjx_imagine.cli import interrupt, run_folder
from mjx_imagine.cli import plan as plan_cli
from mjx_imagine.errors import InputError

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ["--backend", "cpu", "-p", "4", "-g", "1"]
PROG = "python -m mjx_imagine.plan"


def command(*args):
    return [sys.executable, "-m", "mjx_imagine.plan", *map(str, args)]


def plan(*args):
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=300, cwd=ROOT)


def spawn(*args, env=None) -> subprocess.Popen:
    """plan started with stderr piped, Ctrl-C delivered to it as a terminal would (a signal this
    process ignores, as a shell's background job does, would stay ignored in the child)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen(command(*args), cwd=ROOT, stderr=subprocess.PIPE, text=True, env=env)
    finally:
        signal.signal(signal.SIGINT, previous)


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


def files(folder: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def earlier_run(folder: pathlib.Path) -> None:
    """An earlier run's files in `folder`: its record, video and favourite motions."""
    folder.mkdir()
    (folder / "run.json").write_text('{"moves": [], "finished": false, "old": true}\n')
    (folder / "run.gif").write_bytes(b"GIF89a old")
    (folder / "memory.json").write_text('{"capacity": 1, "entries": []}\n')


def interrupted(out: pathlib.Path, *args, after_moves: int | None = 2, after_line: str = "move"):
    """Starts plan, sends SIGINT once `after_moves` progress lines (or, with after_moves None, the
    first line starting with `after_line`) are on stderr; returns (exit status, stderr, seconds from
    the signal to the exit)."""
    proc = spawn(*TINY, "--max-seconds", "60", "--out", out, *args)
    seen, moves = [], 0
    while True:
        line = proc.stderr.readline()
        assert line, "".join(seen)  # the run must not end by itself
        seen.append(line)
        moves += line.startswith("move")
        if (after_moves is None and line.startswith(after_line)) or (after_moves and moves >= after_moves):
            break
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    status = proc.wait(timeout=60)
    return status, "".join(seen) + rest, time.perf_counter() - t0


# ------------------------------------------------------------------------------------------------
# Resources and the output are checked before any work


@pytest.mark.parametrize("args, says", [
    (["-p", "100000000"], "p = 100,000,000 needs about 6.1 TB on the cpu backend; this machine has "),
    (["-g", "1000000000"], "g = 1,000,000,000 with p = 4 may take up to "),
    # On 2 cores at least 3.1 days, within the limit, but up to 2.5 years: refused on the upper end.
    (["-g", "100000000"], "g = 100,000,000 with p = 4 may take up to "),
])
def test_a_request_too_big_for_the_machine_exits_2_before_any_work(tmp_path, args, says):
    r = plan("--backend", "cpu", "-p", "4", *args, "--out", tmp_path / "run")
    line = one_line(r.stderr)
    assert r.returncode == 2 and line.startswith(f"{PROG}: error: {says}"), line
    assert files(tmp_path) == []


def test_an_unwritable_out_exits_2_and_writes_nothing(tmp_path):
    r = plan(*TINY, "--max-seconds", "1", "--out", "/proc/x")
    line = one_line(r.stderr)
    assert r.returncode == 2 and line.startswith(f"{PROG}: error: cannot create output directory "
                                                 f"'/proc/x'"), line
    assert not os.path.exists("/proc/x")


def test_a_folder_holding_anything_but_a_run_is_refused(tmp_path):
    out = tmp_path / "mine"
    earlier_run(out)
    (out / "notes.txt").write_text("keep me")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = plan(*TINY, "--max-seconds", "1", "--out", out)
    line = one_line(r.stderr)
    assert r.returncode == 2 and f"output directory '{out}' holds notes.txt, not a run" in line, line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert files(tmp_path) == ["mine", *sorted(f"mine/{n}" for n in before)]


def test_an_empty_out_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        plan_cli.main([*TINY, "--out", ""])
    assert e.value.code == 2 and one_line(capsys.readouterr().err) == \
        f"{PROG}: error: output directory is empty: give a path"
    assert files(tmp_path) == []


def test_a_second_run_into_a_folder_is_refused_while_the_first_goes_on(tmp_path, capsys):
    first = run_folder.RunFolder(tmp_path / "run")  # what a running plan holds
    with pytest.raises(SystemExit) as e:
        plan_cli.main([*TINY, "--out", str(tmp_path / "run")])
    line = one_line(capsys.readouterr().err)
    assert e.value.code == 2 and line.startswith(f"{PROG}: error: another run is writing "
                                                 f"'{tmp_path / 'run'}'"), line
    first.commit()  # the first run ends: the folder is free again
    run_folder.RunFolder(tmp_path / "run").abandon()


@pytest.mark.parametrize("name, folder, says", [
    ("../escaped", "runs/mine-random-seed0", "is named '../escaped', which is no folder name"),
    ("spheres", "runs/spheres-file-random-seed0", "is named 'spheres', as a shipped terrain is"),
])
def test_a_course_file_names_its_default_folder_by_its_stem(tmp_path, monkeypatch, capsys, name,
                                                             folder, says):
    course = tmp_path / "courses" / ("spheres.json" if name == "spheres" else "mine.json")
    course.parent.mkdir()
    course.write_text(json.dumps(terrain.flat(0, 1.2).to_dict() | {"name": name}))
    monkeypatch.chdir(tmp_path)
    assert plan_cli.main([*TINY, "--max-seconds", "1", "--terrain", str(course)]) == 0
    assert files(tmp_path) == sorted(["courses", f"courses/{course.name}", "runs", folder,
                                      f"{folder}/run.json"])
    err = capsys.readouterr().err
    assert f"{says}: its default folder is named after the file ({folder})" in err, err


def test_a_shipped_terrain_keeps_its_folder_by_name_or_path():
    spheres = terrain.resolve("spheres")
    for given in ("spheres", str(terrain.TERRAIN_DIR / "spheres.json")):
        assert plan_cli.course_name(given, spheres) == ("spheres", None)
    assert run_folder.safe_name("../../a b/.c") == "a-b-.c" and run_folder.safe_name("..") == "course"


def _full_disk(*_, **__):
    import errno

    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_during_the_video_keeps_run_json_and_exits_3(tmp_path, monkeypatch, capfd):
    # The real thing (a 1 MB tmpfs, 16 real s of video) takes 20 s: the writer fails here instead.
    from mjx_imagine.render.video import VideoRecorder

    monkeypatch.setattr(VideoRecorder, "close", _full_disk)
    out = tmp_path / "run"
    assert plan_cli.main([*TINY, "--max-seconds", "2", "--video", "--out", str(out)]) == \
        plan_cli.VIDEO_LOST == 3
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1] == f"{PROG}: the video was not written (No space left on device); " \
                      f"{out / 'run.json'} holds the run" and err[-2].startswith("did not finish")
    assert files(tmp_path) == ["run", "run/run.json"]
    assert "video" not in json.loads((out / "run.json").read_text())


def test_a_full_disk_for_run_json_keeps_the_earlier_run_and_exits_4(tmp_path, monkeypatch, capfd):
    out = tmp_path / "run"
    earlier_run(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(plan_cli, "write_json", _full_disk)
    assert plan_cli.main([*TINY, "--max-seconds", "2", "--out", str(out)]) == plan_cli.RUN_LOST == 4
    assert capfd.readouterr().err.strip().splitlines()[-1] == \
        f"{PROG}: cannot write the run into {out} (No space left on device): nothing written, the " \
        f"earlier run kept"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert files(tmp_path) == ["run", *sorted(f"run/{n}" for n in before)]


# ------------------------------------------------------------------------------------------------
# A run folder is replaced as a whole


def test_an_earlier_run_is_replaced_as_a_whole(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    r = plan(*TINY, "--max-seconds", "2", "--out", out)
    assert r.returncode == 0, r.stderr
    assert f"{out} holds an earlier run (memory.json, run.gif, run.json): this run replaces it" in r.stderr
    assert files(tmp_path) == ["run", "run/run.json"]  # no old file, no temporary sibling left
    record = json.loads((out / "run.json").read_text())
    assert "old" not in record and len(record["moves"]) == 2 and record["interrupted"] is False


def test_a_new_folder_is_made_and_the_swap_works_without_an_atomic_exchange(tmp_path, monkeypatch):
    fresh = run_folder.RunFolder(tmp_path / "a" / "b")
    assert fresh.work == fresh.path and fresh.path.is_dir() and not fresh.replaces
    fresh.abandon()  # nothing was written: the folders it made go again
    assert files(tmp_path) == []
    kept = run_folder.RunFolder(tmp_path / "kept")
    (kept.work / "run.json").write_text("done")
    kept.commit()
    kept.abandon()  # after the commit: nothing to undo
    assert files(tmp_path) == ["kept", "kept/run.json"]
    (tmp_path / "kept" / "run.json").unlink()
    (tmp_path / "kept").rmdir()

    out = tmp_path / "run"
    earlier_run(out)
    monkeypatch.setattr(run_folder, "_exchange", lambda a, b: False)
    folder = run_folder.RunFolder(out)
    assert folder.work.name == f".run.tmp-{os.getpid()}" and folder.replaces == \
        ["memory.json", "run.gif", "run.json"]
    (folder.work / "run.json").write_text("new")
    folder.commit()
    assert files(tmp_path) == ["run", "run/run.json"] and (out / "run.json").read_text() == "new"
    with pytest.raises(InputError, match="is a file"):
        run_folder.RunFolder(out / "run.json")


# ------------------------------------------------------------------------------------------------
# Ctrl-C, at any moment: one line, exit status 130


def test_ctrl_c_mid_run_writes_the_moves_so_far_in_place_of_the_earlier_run(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    status, stderr, seconds = interrupted(out, after_moves=2)
    assert status == 130 and "Traceback" not in stderr and seconds < 5, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"{PROG}: interrupted after ") and f"{out / 'run.json'} holds them" in last
    assert files(tmp_path) == ["run", "run/run.json"]  # the old run.gif and memory.json are gone
    record = json.loads((out / "run.json").read_text())
    moves = record["moves"]
    assert record["interrupted"] is True and record["finished"] is False and "old" not in record
    assert len(moves) >= 2 and f"after {len(moves)} moves" in last
    assert [m["t"] for m in moves] == [float(i + 1) for i in range(len(moves))]
    assert record["real_seconds"] == moves[-1]["t"]


def test_ctrl_c_mid_run_of_the_pipelined_loop(tmp_path):
    out = tmp_path / "run"
    status, stderr, _ = interrupted(out, "--realtime", "--latency", "0", after_moves=2)
    assert status == 130 and "Traceback" not in stderr, stderr
    assert (out / "run.json").exists(), stderr
    record = json.loads((out / "run.json").read_text())
    assert record["interrupted"] is True and record["mode"] == "latency" and len(record["moves"]) >= 2
    assert all(h["before_move"] <= len(record["moves"]) for h in record["holds"])


def test_ctrl_c_before_the_first_move_writes_nothing_and_keeps_the_earlier_run(tmp_path):
    out = tmp_path / "run"
    earlier_run(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # The imagination is built: from here JAX compiles the search before the first move.
    status, stderr, seconds = interrupted(out, after_moves=None, after_line="planning on")
    assert status == 130 and seconds < 5, stderr
    lines = stderr.strip().splitlines()
    assert lines[-1] == f"{PROG}: interrupted before the first move; nothing written, the earlier " \
                        f"run in {out} kept" and "Traceback" not in stderr, stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert files(tmp_path) == ["run", *sorted(f"run/{n}" for n in before)]


def test_the_start_up_imports_mujoco_without_its_opengl():
    # `import mujoco` imports glfw unless MUJOCO_GL says otherwise, and glfw starts a Python child
    # to read its library's version: a Ctrl-C at that moment left the child printing a
    # BrokenPipeError traceback on the command's stderr after its one line.
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "mjx_imagine.plan", "--terrain", "nosuch"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={k: v for k, v in os.environ.items() if k != "MUJOCO_GL"})
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines()
                if line.startswith("import time:")}
    assert r.returncode == 2 and "mujoco" in imported and "glfw" not in imported, r.stderr[-2000:]


@pytest.mark.parametrize("delay", [0.15, 0.6, 1.2])
def test_ctrl_c_during_the_imports_and_jax_start_up_is_one_line(tmp_path, delay):
    # Within the first second Python imports NumPy, JAX and MuJoCo; Ctrl-C there once printed a
    # 45-line traceback, or was swallowed by JAX's gc callback and the run went on to exit 0.
    # Timed from its start: a cold command's start-up, without the suite's compilation cache, which
    # would have it planning its first move by 1.2 s.
    proc = spawn(*TINY, "--max-seconds", "60", "--out", tmp_path / "run",
                 env=dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false"))
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    t0 = time.perf_counter()
    stderr = proc.stderr.read()
    assert proc.wait(timeout=60) == 130 and time.perf_counter() - t0 < 5, stderr
    assert stderr.strip().splitlines()[-1].startswith(f"{PROG}: interrupted") and "Traceback" not in stderr
    assert "Exception ignored" not in stderr
    assert not any(line.startswith("move") for line in stderr.splitlines())
    assert files(tmp_path) == []


def test_the_handler_does_not_lose_ctrl_c_inside_a_gc_callback(capfd):
    """Raised inside a gc callback, KeyboardInterrupt is printed and ignored ("Exception ignored in
    _xla_gc_callback"); the handler sends the signal again once the callback is done."""
    inside = threading.Event()

    def slow_callback(phase, info):
        if phase == "start":
            inside.set()
            t = time.perf_counter()
            while time.perf_counter() - t < 0.3:  # Python code, where the handler runs
                pass

    sender = threading.Timer(0.1, signal.pthread_kill, (threading.main_thread().ident, signal.SIGINT))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # even if the runner ignores it
    try:
        with interrupt.handled(PROG) as stop:
            stop.mode = "raise"
            gc.callbacks.append(slow_callback)
            t0 = time.perf_counter()
            with pytest.raises(KeyboardInterrupt):
                sender.start()
                gc.collect()  # the signal arrives in the callback, which ends without it
                while time.perf_counter() - t0 < 3:  # it arrives again, outside
                    pass
            assert inside.is_set() and stop.requested and time.perf_counter() - t0 < 1.5
    finally:
        gc.callbacks.remove(slow_callback)
        signal.signal(signal.SIGINT, previous)
    assert "Exception ignored" not in capfd.readouterr().err


# ------------------------------------------------------------------------------------------------
# Help and progress


def test_long_generations_get_a_progress_line_each(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plan_cli, "LONG_GENERATION", 0.0)  # every generation counts as long here
    assert plan_cli.main(["--backend", "cpu", "-p", "4", "-g", "2", "--max-seconds", "2", "--out",
                          str(tmp_path / "run")]) == 0
    lines = [s for s in capsys.readouterr().err.splitlines() if s.startswith("  generation")]
    assert [s.rsplit(":", 1)[0] for s in lines] == [
        f"  generation {i}/2 of planning cycle {c}" for c in (1, 2) for i in (1, 2)], lines


def test_mujoco_warnings_during_a_run_are_one_line_and_in_run_json(tmp_path, monkeypatch, capfd):
    from test_planner import unstable_steps

    episode = plan_cli._episode

    def warned(*args):  # an unstable imagined step, as a mismatched or calibrating run meets them
        unstable_steps(2)
        return episode(*args)

    monkeypatch.setattr(plan_cli, "_episode", warned)
    assert plan_cli.main([*TINY, "--max-seconds", "1", "--out", str(tmp_path / "run")]) == 0
    err = capfd.readouterr().err
    assert "WARNING" not in err and "C MuJoCo warned of an unstable simulation 2 times" in err, err
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["mujoco_warnings"] == {"Nan, Inf or huge value in CTRL": 2}


def test_quiet_prints_nothing(tmp_path):
    r = plan(*TINY, "--max-seconds", "2", "--quiet", "--out", tmp_path / "run")
    assert r.returncode == 0 and r.stderr == "" and r.stdout == ""
    assert len(json.loads((tmp_path / "run" / "run.json").read_text())["moves"]) == 2


def test_help_gives_every_default_and_names_the_terrains_and_backends():
    parser = plan_cli.build_parser()
    undocumented = [a.option_strings[-1] for a in parser._actions
                    if a.help != "show this help message and exit" and "default" not in (a.help or "")]
    assert undocumented == []
    r = plan("--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for name in terrain.available():
        assert name in text
    for backend, words in plan_cli.BACKEND_HELP.items():
        assert f"{backend} {words}" in text
    # A compile figure says what was measured, where and when.
    assert "2-core CPU, 2026-" in text and "on an H100, 2026-" in text


def test_the_mjx_and_warp_backends_say_while_they_compile(capsys, monkeypatch):
    from mjx_imagine.config import PlanConfig
    from mjx_imagine.planning import realtime

    calls = []
    monkeypatch.setattr(realtime, "warm_up", lambda im, config, prediction: calls.append((im, config)) or time.sleep(0.2))
    with interrupt.handled(PROG) as stop:
        plan_cli.compile_first("im", PlanConfig(population=4096), stop,
                               lambda text="", end="\n": print(text, end=end, file=sys.stderr), False)
    assert calls == [("im", PlanConfig(population=4096))]
    assert capsys.readouterr().err == "compiling the imagination for p = 4,096 ... 0 s\n"

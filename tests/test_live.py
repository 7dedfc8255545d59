"""The live view (issue #39): plan --live in a real headless Chromium, driven by Selenium, on the cpu
backend at tiny sizes; python -m mjx_imagine.view over a finished run; the bad cases. The drawing
is checked in the canvas's pixels (the page's robot and winner colours), not only in its HTML.
The browser tests are skipped, with the reason, where Debian's chromium and chromium-driver or
selenium are missing (.ci/run installs them)."""

import json
import os
import pathlib
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

from mjx_imagine import terrain
from mjx_imagine.cli import plan as plan_cli
from mjx_imagine.cli import view as view_cli
from mjx_imagine.config import PlanConfig
from mjx_imagine.planning.episode import run_episode
from mjx_imagine.planning.watch import Watch

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ["--backend", "cpu", "-p", "8", "-g", "2"]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
ROBOT, WINNER = (0x1F, 0x4F, 0xD1), (0xA0, 0x20, 0xF0)  # the page's colours (page.html)
WAIT = 60  # s: the most any step below may take on a loaded 2-core machine before it counts as failed


def browser():
    """A headless Chromium under Selenium (the test quits it), or a skip with the reason."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[test]')")
    if CHROMIUM is None or DRIVER is None:
        pytest.skip("no chromium and chromium-driver here (apt-get install chromium chromium-driver)")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1280,1000"):
        options.add_argument(flag)
    return webdriver.Chrome(options=options, service=Service(DRIVER))


def until(driver, condition, what: str):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, WAIT, poll_frequency=0.05).until(lambda d: condition(d), what)


def rows(driver) -> int:
    return driver.execute_script("return document.querySelectorAll('#moves tbody tr').length")


def status(driver) -> str:
    return driver.execute_script("return document.getElementById('status').textContent")


def pixels(driver) -> np.ndarray:
    """The world canvas as (h, w, 4) uint8, read back from the page as a PNG."""
    import base64
    import io

    from PIL import Image

    url = driver.execute_script("return document.getElementById('world').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def count(image: np.ndarray, colour, tolerance: int = 6) -> int:
    return int(np.all(np.abs(image[..., :3].astype(int) - colour) <= tolerance, axis=-1).sum())


def spawn(module: str, *args) -> tuple[subprocess.Popen, queue.Queue]:
    """A command of ours, its stderr lines read into a queue as they come."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=ROOT,
                                stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    lines = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True).start()
    return proc, lines


def address(lines: queue.Queue, prefix: str) -> str:
    seen = []
    while True:
        line = lines.get(timeout=WAIT)
        seen.append(line)
        if "http://" in line and line.startswith(prefix):
            return line.split(" on ", 1)[1].split()[0]
        assert len(seen) < 50, seen


def test_live_run_draws_the_robot_and_ghosts_and_outlives_its_browsers(tmp_path):
    driver = browser()
    out = tmp_path / "run"
    proc, lines = spawn("mjx_imagine.plan", "--terrain", "flat", *TINY, "--max-seconds", "5",
                        "--live", "--port", "0", "--paused", "--out", out)
    try:
        url = address(lines, "live view on http://127.0.0.1:")
        driver.get(url)
        # Paused before the first move: the course and the robot on the start line, no move yet.
        until(driver, lambda d: status(d) == "paused before move 1", "the paused status")
        assert rows(driver) == 0
        until(driver, lambda d: count(pixels(d), ROBOT) > 300, "the robot on the start line")
        assert count(pixels(driver), WINNER) == 0  # no cycle yet, so no ghosts
        # One move at a time: the list grows as each completes, and the planner pauses again.
        step = driver.find_element("id", "step")
        for n in (1, 2):
            step.click()
            until(driver, lambda d: rows(d) == n and status(d) == f"paused before move {n + 1}",
                  f"move {n} listed")
        until(driver, lambda d: count(pixels(d), WINNER) > 100 and count(pixels(d), ROBOT) > 300,
              "the robot and the winner's ghost drawn")
        cells = driver.execute_script(
            "return Array.from(document.querySelectorAll('#moves tbody tr:last-child td'), td => td.textContent)")
        assert cells[:2] == ["2", "plan"] and cells[2].startswith(("+", "-")), cells
        shot = pathlib.Path(os.environ.get("MJX_IMAGINE_ARTEFACTS", tmp_path)) / "live.png"
        shot.parent.mkdir(parents=True, exist_ok=True)
        assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        # A second page sees the same run; closing every page resumes the paused planner.
        driver.switch_to.new_window("tab")
        driver.get(url)
        until(driver, lambda d: rows(d) == 2 and status(d).startswith("paused"), "the second page")
    finally:
        driver.quit()
    assert proc.wait(timeout=WAIT) == 0
    record = json.loads((out / "run.json").read_text())
    assert len(record["moves"]) > 2 and record["live"]["course"]["length"] == record["course_length"]
    planned = [m for m in record["moves"] if m["kind"] == "plan"]
    winners = [[g for g in m["live"]["ghosts"] if g["role"] == "winner"] for m in planned]
    # the ghost drawn as the winner is the cycle's own I_F: its imagined dx is the move's
    assert all(len(w) == 1 and abs(w[0]["dx"] - m["imagined_dx"]) < 1e-3 for w, m in zip(winners, planned))


def test_view_draws_a_finished_run_and_its_slider_moves_the_drawing(tmp_path):
    from mjx_imagine.io import write_json
    from mjx_imagine.live.watcher import Live

    t = terrain.resolve("spheres")
    live = Live(t, port=0)
    try:
        record = run_episode(t, PlanConfig(algo="de", generations=2, population=8, backend="cpu",
                                           max_seconds=4), watch=live)
    finally:
        live.close()
    (tmp_path / "run").mkdir()
    write_json(tmp_path / "run" / "run.json", record)
    driver = browser()
    proc, lines = spawn("mjx_imagine.view", tmp_path / "run", "--port", "0")
    try:
        driver.get(address(lines, "view of "))
        n = len(record["moves"])
        until(driver, lambda d: rows(d) == n, "every move listed")
        slider = driver.find_element("id", "slider")
        assert slider.get_attribute("max") == str(n) and slider.get_attribute("value") == str(n)
        at_end = pixels(driver)
        from selenium.webdriver.common.keys import Keys

        shown = lambda d: d.find_element("id", "at").text  # noqa: E731
        slider.send_keys(Keys.HOME)  # back to the start line: the robot there, no ghosts
        until(driver, lambda d: shown(d) == "start", "the slider at the start")
        at_start = pixels(driver)
        slider.send_keys(Keys.ARROW_RIGHT)  # the first move: its ghosts
        until(driver, lambda d: shown(d).startswith("move 1 of"), "the slider at move 1")
        after_one = pixels(driver)
        assert count(at_end, ROBOT) > 300 and count(at_start, ROBOT) > 300
        assert count(at_start, WINNER) == 0 and count(after_one, WINNER) > 20
        changed = np.any(at_start != after_one, axis=-1).mean()
        assert changed > 0.001, changed
    finally:
        driver.quit()
        proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=WAIT) == 130


def taken_port():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    return sock, sock.getsockname()[1]


def exit_line(capsys, fn, argv) -> str:
    with pytest.raises(SystemExit) as e:
        fn(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_a_port_in_use_and_other_bad_cases_exit_2_before_any_work(tmp_path, capsys):
    sock, port = taken_port()
    try:
        out = tmp_path / "run"
        line = exit_line(capsys, plan_cli.main, ["--terrain", "flat", *TINY, "--live", "--port",
                                                 str(port), "--out", str(out)])
        assert f"127.0.0.1:{port} is in use" in line
        assert not out.exists()  # refused before its folder was made
        assert "needs --live" in exit_line(capsys, plan_cli.main, ["--port", "9", "--out", str(out)])
        assert "port number" in exit_line(capsys, plan_cli.main, ["--live", "--port", "70000"])
        # view: a run without its live record, a missing one, a port in use
        (tmp_path / "old").mkdir()
        (tmp_path / "old" / "run.json").write_text('{"moves": [{"index": 0}], "finished": false}')
        assert "plan it with --live" in exit_line(capsys, view_cli.main, [str(tmp_path / "old"), "--port", "0"])
        assert "does not exist" in exit_line(capsys, view_cli.main, [str(tmp_path / "nothing")])
        (tmp_path / "old" / "run.json").write_text(json.dumps(
            {"moves": [], "live": {"format": 1, "course": {}, "start": []}}))
        assert "is in use" in exit_line(capsys, view_cli.main, [str(tmp_path / "old"), "--port", str(port)])
    finally:
        sock.close()


def test_the_live_extra_missing_exits_2_with_its_install_line(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "websockets" else real(name, *a))
    line = exit_line(capsys, plan_cli.main, ["--live", "--out", str(tmp_path / "run")])
    assert "pip install -e '.[live]'" in line and not (tmp_path / "run").exists()


class Counting(Watch):
    def __init__(self):
        self.calls = {"between": 0, "imagined": 0, "cycled": 0, "moved": 0, "ended": 0}
        self.frames = []

    def between(self, moves):
        self.calls["between"] += 1

    def imagined(self, rates, result):
        self.calls["imagined"] += 1
        self.frames.append(result.frames.shape)

    def cycled(self, cycle, state):
        self.calls["cycled"] += 1

    def moved(self, move, frames, cycle):
        self.calls["moved"] += 1

    def ended(self, record):
        self.calls["ended"] += 1


def test_a_watch_sees_every_generation_and_move_and_changes_nothing_of_the_run():
    t = terrain.resolve("rectangles")
    config = PlanConfig(algo="pso", generations=3, population=6, backend="cpu", max_seconds=4, seed=5)
    plain = run_episode(t, config)
    watch = Counting()
    watched = run_episode(t, config, watch=watch)
    moves, planned = len(plain["moves"]), sum(m["kind"] == "plan" for m in plain["moves"])
    assert watch.calls == {"between": moves, "imagined": 3 * planned, "cycled": planned,
                           "moved": moves, "ended": 1}
    assert set(watch.frames) == {(6, 50, 7)}  # every generation's robots, at 50 Hz
    strip = ("wall_seconds", "planning_wall_seconds", "mission_wall_seconds")
    assert {k: v for k, v in plain.items() if k not in strip} == \
        {k: v for k, v in watched.items() if k not in strip}


def test_planning_while_moving_is_watched_alike_and_unchanged_by_it():
    from mjx_imagine.planning.realtime import FixedLatency, run_pipelined

    t = terrain.resolve("spheres")
    config = PlanConfig(algo="de", generations=2, population=6, backend="cpu", max_seconds=4, seed=1)
    plain = run_pipelined(t, config, FixedLatency(0.0))
    watch = Counting()
    watched = run_pipelined(t, config, FixedLatency(0.0), watch=watch)
    # every plan made is watched, the one discarded or left unexecuted at the cap included
    cycles = sum(m["kind"] == "plan" for m in plain["moves"]) + plain["discarded_plans"]
    assert watch.calls["moved"] == len(plain["moves"]) and watch.calls["ended"] == 1
    assert cycles <= watch.calls["cycled"] <= cycles + 1 and watch.calls["imagined"] == 2 * watch.calls["cycled"]
    strip = ("wall_seconds", "planning_wall_seconds", "mission_wall_seconds", "discarded_planning_wall_seconds",
             "moves")
    assert {k: v for k, v in plain.items() if k not in strip} == \
        {k: v for k, v in watched.items() if k not in strip}
    assert [{k: v for k, v in m.items() if k != "planning_wall"} for m in plain["moves"]] == \
        [{k: v for k, v in m.items() if k != "planning_wall"} for m in watched["moves"]]


def test_ctrl_c_while_paused_ends_the_run_with_run_json_whole(tmp_path):
    from websockets.sync.client import connect

    out = tmp_path / "run"
    proc, lines = spawn("mjx_imagine.plan", "--terrain", "flat", *TINY, "--live", "--port", "0",
                        "--paused", "--out", out)
    url = address(lines, "live view on ").replace("http://", "ws://") + "/ws"

    def until_message(ws, want):
        while True:
            message = json.loads(ws.recv(timeout=WAIT))
            if want(message):
                return message

    with connect(url, max_size=None) as ws:
        until_message(ws, lambda m: m["type"] == "status" and m["paused"] and m["moves"] == 0)
        ws.send(json.dumps({"type": "step"}))
        move = until_message(ws, lambda m: m["type"] == "move")["move"]
        until_message(ws, lambda m: m["type"] == "status" and m["paused"] and m["moves"] == 1)
        proc.send_signal(signal.SIGINT)
        end = until_message(ws, lambda m: m["type"] == "end")
    assert proc.wait(timeout=WAIT) == 130
    assert end["interrupted"] and end["moves"] == 1
    record = json.loads((out / "run.json").read_text())
    assert record["interrupted"] and [m["rates"] for m in record["moves"]] == [move["rates"]]
    rest = [lines.get(timeout=WAIT) for _ in range(lines.qsize())]
    assert "interrupted after 1 move" in "".join(rest)


def test_a_cycle_run_as_one_program_gets_its_ghosts_imagined_again():
    # The mjx, warp and fused-on-GPU cycles tell the watch no generation: the watch imagines the
    # winner and some of the last generation again. Shown here on the cpu imagination, which
    # repeats a motion bitwise, so the winner's ghost must score the cycle's own fitness.
    import jax

    from mjx_imagine import world
    from mjx_imagine.imagination.imagine import Imagination
    from mjx_imagine.live.watcher import GHOSTS, Live
    from mjx_imagine.planning.cycle import plan_cycle

    t = terrain.resolve("spheres")
    im = Imagination(t, backend="cpu")
    state = world.capture(world.start(im.model))
    cycle = plan_cycle(im, state, jax.random.key(3), "pso", 3, 10)
    live = Live(t, port=0).attach(im)
    try:
        live.cycled(cycle, state)
        drawn = live.drawn[id(cycle)]
    finally:
        live.close()
    winner = [g for g in drawn["ghosts"] if g["role"] == "winner"]
    assert len(winner) == 1 and abs(winner[0]["dx"] - cycle.fitness) < 1e-4
    assert 1 < len(drawn["ghosts"]) <= GHOSTS
    assert [b for b, _ in drawn["generations"]] == [round(float(h), 4) for h in cycle.history]
    assert all(m is None for _, m in drawn["generations"])  # no median known there


def test_the_server_sends_every_message_to_each_page_and_refuses_other_sites():
    import urllib.error
    import urllib.request

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from mjx_imagine.live.server import Server

    heard = []
    server = Server("127.0.0.1", 0, b"<html>the page</html>", on_message=heard.append)
    try:
        server.publish('{"n": 1}')
        with urllib.request.urlopen(server.address + "/") as r:
            assert r.read() == b"<html>the page</html>" and r.headers["Content-Type"].startswith("text/html")
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(server.address + "/../etc/passwd")
        ws_url = server.address.replace("http://", "ws://") + "/ws"
        with pytest.raises(InvalidStatus, match="403"):
            connect(ws_url, origin="http://elsewhere.example")
        host = server.address.removeprefix("http://")
        with connect(ws_url, origin=f"http://{host}") as a, connect(ws_url) as b:
            server.publish('{"n": 2}')
            # each page gets everything from the first message, whenever it connected
            assert [a.recv(timeout=WAIT), a.recv(timeout=WAIT)] == ['{"n": 1}', '{"n": 2}']
            assert [b.recv(timeout=WAIT), b.recv(timeout=WAIT)] == ['{"n": 1}', '{"n": 2}']
            a.send('{"type": "pause", "paused": true}')
            a.send("not json")
            b.send('{"type": "step"}')
        server.publish('{"n": 3}')  # nobody listens: it is kept, nothing waits
    finally:
        server.close()
    assert {m["type"] for m in heard} == {"pause", "step"}


def test_the_realtime_study_shows_each_run_in_turn(tmp_path, capsys):
    from websockets.sync.client import connect

    from mjx_imagine.cli import realtime as realtime_cli
    from mjx_imagine.live.watcher import Live
    from mjx_imagine.studies import realtime

    sock, port = taken_port()
    try:
        line = exit_line(capsys, realtime_cli.main, ["--out", str(tmp_path / "s"), "--live", "--port", str(port)])
        assert "is in use" in line and not (tmp_path / "s").exists()
    finally:
        sock.close()
    live = Live(port=0)
    heard = []
    with connect(live.address.replace("http://", "ws://") + "/ws", max_size=None) as ws:
        reader = threading.Thread(target=lambda: [heard.append(json.loads(m)) for m in ws], daemon=True)
        reader.start()
        realtime.study(tmp_path / "s", terrains_=("flat",), algos=("random",), trials=1, population=4,
                       generations=1, length=2.0, max_seconds=2.0, parts=("loops",), live=live)
        live.close()
        reader.join(WAIT)
    rows = [json.loads(r) for r in (tmp_path / "s" / "runs.jsonl").read_text().splitlines()]
    courses = [m for m in heard if m["type"] == "course"]
    assert len(courses) == len(rows) == 3  # one a loop, each with its own title
    assert len({c["title"] for c in courses}) == 3 and all("flat trial 0" in c["title"] for c in courses)
    ends = [m for m in heard if m["type"] == "end"]
    assert [e["real_seconds"] for e in ends] == [r["real_seconds"] for r in rows]
    # what a page that connects now is sent: the last run alone, from its course
    assert json.loads(live.server.history[0]) == courses[-1]

"""Fuzzed inputs: any bytes, and any JSON-like structure near a valid one, in a terrain file, a memory
file, a run.json or a trials.jsonl (with its sweep.json) give a valid object or the library's
InputError, never another exception."""

import copy
import json
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjx_imagine import terrain
from mjx_imagine.errors import InputError, MemoryFileError, TerrainError
from mjx_imagine.planning.memory import Memory
from mjx_imagine.render import figures
from mjx_imagine.studies.trials import report, stats, store

EXAMPLES = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
FEW = settings(EXAMPLES, max_examples=6)  # the ones that draw figures

NAMES = st.sampled_from(["flat", "spheres", "random", "de", "pso", "box", "sphere", "2x30", "x", "",
                         "$", "$a$b", "\n", "\x00", "mjx_imagine.terrain/1", "mjx_imagine.memory/1"])
SCALARS = (st.none() | st.booleans() | st.integers() | st.integers(-10**400, 10**400)
           | st.floats() | st.text(max_size=12) | NAMES)
KEYS = st.text(max_size=8) | st.sampled_from(
    ["format", "kind", "seed", "length", "obstacles", "shape", "x", "z", "size", "name", "capacity",
     "entries", "rates", "real_dx", "moves", "t", "imagined_dx", "kind", "terrain", "key", "config",
     "algo", "trial", "finished", "real_seconds", "max_seconds", "wall_seconds", "stuck_events"])
JSONISH = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=5)
                       | st.dictionaries(KEYS, inner, max_size=6), max_leaves=20)


def _slots(node):
    """Every (container, key) in a JSON structure."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in list(items):
        yield node, k
        yield from _slots(v)


@st.composite
def mutated(draw, base):
    """A valid structure with one to three of its values replaced by anything, or removed."""
    value = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        slots = list(_slots(value))
        if not slots:
            break
        container, key = draw(st.sampled_from(slots))
        if draw(st.integers(0, 4)) == 0:
            del container[key]
        else:
            container[key] = draw(JSONISH)
    return value


def near(base):
    """Bytes of a structure near `base`, or of anything, or any bytes, sometimes cut short."""
    text = st.one_of(mutated(base), JSONISH).map(json.dumps)
    cut = st.tuples(text, st.integers(0, 400)).map(lambda t: t[0][:t[1]] if t[1] < 200 else t[0])
    return st.one_of(cut.map(str.encode), st.binary(max_size=200))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


# ------------------------------------------------------------------------------------------------
# Terrain files

TERRAIN = terrain.generate("rectangles", 3).to_dict()


@EXAMPLES
@given(data=near(TERRAIN))
def test_a_terrain_file_loads_or_is_a_terrain_error(scratch, data):
    path = scratch / "terrain.json"
    path.write_bytes(data)
    try:
        t = terrain.load(path)
    except TerrainError as e:
        assert "\n" not in str(e)
        return
    assert isinstance(t, terrain.Terrain) and terrain.from_dict(t.to_dict()) == t


@EXAMPLES
@given(d=mutated(TERRAIN) | JSONISH)
def test_a_terrain_description_is_a_terrain_or_a_terrain_error(d):
    try:
        t = terrain.from_dict(d)
    except TerrainError as e:
        # names the field at fault (a description read from no file: load names the file)
        assert re.search(r"\b(format|kind|seed|length|name|obstacles?)\b", str(e)) or \
            (not isinstance(d, dict) and "JSON object" in str(e)), str(e)
        return
    assert t.kind in terrain.KINDS and 1.0 <= t.length <= terrain.MAX_LENGTH


# ------------------------------------------------------------------------------------------------
# Memory files

MEMORY = Memory(3, [([1.0, -2.0, 6.0, 0.5], 0.4), ([0.0, 0.0, -6.0, 3.0], 0.1)]).to_dict()


@EXAMPLES
@given(data=near(MEMORY))
def test_a_memory_file_loads_or_is_a_memory_file_error(scratch, data):
    path = scratch / "memory.json"
    path.write_bytes(data)
    try:
        m = Memory.load(path)
    except MemoryFileError as e:
        assert "\n" not in str(e)
        return
    assert isinstance(m, Memory) and len(m) <= m.capacity and Memory.from_dict(m.to_dict()) == m


# ------------------------------------------------------------------------------------------------
# run.json, as `render plot` reads it

RUN = {"terrain": {"name": "flat-0", "kind": "flat", "length": 8.0}, "algo": "de", "finished": True,
       "real_seconds": 3.0, "stuck_events": 0,
       "moves": [{"t": 1.0, "kind": "plan", "x": 0.2, "real_dx": 0.2, "imagined_dx": 0.25},
                 {"t": 2.0, "kind": "recovery", "x": 0.1, "real_dx": -0.1, "imagined_dx": None,
                  "stuck": True},
                 {"t": 3.0, "kind": "plan", "x": 0.5, "real_dx": 0.4, "imagined_dx": 0.3}]}


@EXAMPLES
@given(data=near(RUN))
def test_a_run_record_loads_or_is_an_input_error(scratch, data):
    path = scratch / "run.json"
    path.write_bytes(data)
    try:
        record = figures.load_run(path)
    except InputError as e:
        assert "\n" not in str(e)
        return
    assert isinstance(record["moves"], list)


@FEW
@given(record=mutated(RUN))
def test_a_run_record_that_loads_is_drawn(scratch, record):
    try:
        info = figures.run_plot(record, scratch / "plot.png")
    except InputError as e:
        # names the record, and the move and field at fault or the moves it lacks
        assert re.fullmatch(r"run record( is not a run record \(a 'moves' list.*\)"
                            r"|: move \d+: (t|x|real_dx|imagined_dx|kind) must .*)", str(e)), str(e)
        return
    assert info["moves"] == len(record["moves"])


# ------------------------------------------------------------------------------------------------
# trials.jsonl and sweep.json, as `trials report` reads them


def _row(config, terrain_kind, trial, algo, seconds, cap=20.0):
    g, p = config.split("x")
    return {"key": f"{config}/{terrain_kind}/{trial}/{algo}", "config": config, "generations": int(g),
            "population": int(p), "terrain": terrain_kind, "trial": trial, "algo": algo,
            "finished": seconds is not None, "real_seconds": cap if seconds is None else seconds,
            "max_seconds": cap, "wall_seconds": 1.0, "stuck_events": 0, "backend": "cpu",
            "course_length": 8.0}


ROWS = [_row(c, k, t, a, s) for c, k, t, a, s in [
    ("2x30", "flat", 0, "random", 5.0), ("2x30", "flat", 0, "de", 7.5), ("2x30", "flat", 0, "pso", None),
    ("2x30", "flat", 1, "random", 9.0), ("2x30", "flat", 1, "de", 4.0), ("2x30", "flat", 1, "pso", 6.0),
    ("4x5", "spheres", 0, "random", 12.0), ("4x5", "spheres", 0, "de", None),
    ("4x5", "spheres", 1, "random", 14.0), ("4x5", "spheres", 1, "de", 11.0)]]
SPEC = {"format": "mjx_imagine.trials/1", "configs": ["2x30", "4x5"], "terrains": ["flat", "spheres"],
        "algos": ["random", "de", "pso"], "trials": 2, "seed": 0, "max_seconds": 20.0,
        "command": "python -m mjx_imagine.trials"}

LINES = st.lists(st.one_of(st.sampled_from(ROWS).map(json.dumps), mutated(ROWS[0]).map(json.dumps),
                           st.sampled_from(ROWS).flatmap(lambda r: mutated(r)).map(json.dumps),
                           JSONISH.map(json.dumps), st.text(max_size=40)), max_size=12)
TRIALS = st.one_of(LINES.map(lambda lines: "\n".join(lines).encode()), st.binary(max_size=300))
SWEEP = st.one_of(st.just(SPEC), mutated(SPEC), JSONISH).map(json.dumps).map(str.encode) \
    | st.binary(max_size=80)


def _folder(scratch, trials: bytes, sweep: bytes | None):
    out = scratch / "sweep"
    out.mkdir(exist_ok=True)
    (out / "trials.jsonl").write_bytes(trials)
    (out / "sweep.json").unlink(missing_ok=True)
    if sweep is not None:
        (out / "sweep.json").write_bytes(sweep)
    return out


@EXAMPLES
@given(trials=TRIALS, sweep=st.none() | SWEEP)
def test_a_trials_log_reads_and_its_report_loads_or_is_an_input_error(scratch, trials, sweep):
    out = _folder(scratch, trials, sweep)
    runs, info = store.read_runs(out / "trials.jsonl")
    assert all(isinstance(k, str) and r["key"] == k for k, r in runs.items())
    assert info["unreadable"] == len(info["unreadable_lines"])
    try:
        grid, spec, info = stats.load_grid(out)
    except InputError as e:
        assert "\n" not in str(e)
        return
    assert grid.rows and all(store.report_row_ok(r) for r in grid.rows)
    table = stats.table_rows(grid)
    summary = stats.statistics(grid) | {"read": info}
    json.dumps(summary)  # stats.json can be written
    md = report.report_markdown(out, grid, spec, table, summary)
    assert f"- Runs recorded: {len(grid.rows)}" in md and report.table_markdown(table) in md


@FEW
@given(trials=LINES.map(lambda lines: "\n".join(lines).encode()), sweep=st.none() | SWEEP)
def test_a_trials_log_that_loads_is_reported_with_its_figures(scratch, trials, sweep):
    out = _folder(scratch, trials, sweep)
    try:
        written = report.report(out)
    except InputError as e:
        # names the log, and its damaged lines or that it is empty
        assert re.fullmatch(f"{re.escape(str(out / 'trials.jsonl'))} holds no run to report: "
                            r"(every line is damaged \(line .*\)|it is empty)", str(e)), str(e)
        return
    assert all(p.exists() for p in written)

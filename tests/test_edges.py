"""The edges a user meets (issue #31), through the command line as a user runs it: requests too big
for the machine, outputs that cannot be written (real unwritable paths under /proc), and damaged
records. Each asserts the exit status, the one line on stderr and what is on disk afterwards."""

import json
import pathlib
import subprocess
import sys

import pytest

from mjx_imagine import io, resources
from mjx_imagine.errors import InputError

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ["--terrains", "flat", "--algos", "random", "--trials", "1", "--length", "1.2",
        "--max-seconds", "2", "--backend", "cpu", "--no-report"]


def run(module, *args):
    return subprocess.run([sys.executable, "-m", f"mjx_imagine.{module}", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


def one_line(r, code=2) -> str:
    """The command exited `code` with one line on stderr and no traceback; returns that line."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == code and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def files(folder: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ------------------------------------------------------------------------------------------------
# Resources: a request that cannot fit or cannot end is refused before any work


@pytest.mark.parametrize("argv, says", [
    (["--configs", "2x100000000", *TINY], "p = 100,000,000 needs about 6.1 TB on the cpu backend; "
                                          "this machine has"),
    (["--configs", "1000000000x5", *TINY], "g = 1,000,000,000 with p = 5 may take up to"),
    (["--configs", "1x2", *TINY, "--trials", "1000000000"], "1,000,000,000 runs need about"),
    (["--configs", "1x2", *TINY, "--trials", "400", "--workers", "400"], "400 worker processes"),
])
def test_a_request_too_big_for_the_machine_exits_2_before_any_work(tmp_path, argv, says):
    line = one_line(run("trials", *argv, "--out", tmp_path / "sweep"))
    assert says in line and "error" in line
    assert files(tmp_path) == []  # no folder, no sweep.json, no terrain


def test_the_estimate_scales_with_the_request_and_the_free_memory():
    need = resources.check_request("cpu", 5, 30, max_seconds=300, free=10**10)
    assert need.seconds_min < need.seconds_max < 3600 and need.host_bytes < 10**9
    with pytest.raises(InputError, match=r"^p = 100,000,000 needs about 6.1 TB on the cpu backend; "
                                         r"this machine has 23 GB free$"):
        resources.check_request("cpu", 100_000_000, 2, free=23 * 10**9)
    # On an accelerator the robots count against its memory, the host keeps its own.
    with pytest.raises(InputError, match="of gpu memory on the mjx backend; the device has 1 GB free"):
        resources.check_request("mjx", 1_000_000, 2, on="gpu", free=10**11, device_free=10**9)
    assert resources.check_request("mjx", 4096, 4, on="gpu", free=10**9, device_free=10**9).device_bytes \
        == 4096 * resources.MJX_BYTES_PER_ROBOT
    # The mjx backend's stacked runner holds every run's robots at once; the cpu pool one run each.
    batched = resources.estimate("mjx", [(30, 30)], runs=100, batched=True, on="cpu")
    pooled = resources.estimate("cpu", [(30, 30)], runs=100, workers=2)
    assert batched.robots == 3000 and pooled.robots == 60


# ------------------------------------------------------------------------------------------------
# Outputs are checked first: an unwritable or wrong path exits 2 before anything is computed


@pytest.fixture
def inputs(tmp_path):
    """A run.json and a video to draw from, in their own folder."""
    import imageio.v3 as iio
    import numpy as np

    folder = tmp_path / "in"
    folder.mkdir()
    moves = [{"t": i + 1.0, "x": 0.1 * i, "real_dx": 0.1, "imagined_dx": 0.12} for i in range(3)]
    (folder / "run.json").write_text(json.dumps({"terrain": "flat", "algo": "de", "moves": moves}))
    iio.imwrite(folder / "run.gif", np.zeros((4, 8, 8, 3), np.uint8))
    return folder


OUTPUTS = [
    ("trials", ["--configs", "1x2", *TINY, "--out", "/proc/x"], "cannot create output directory '/proc/x'"),
    ("trials", ["--configs", "1x2", *TINY, "--out", "/proc/1/x"],
     "'/proc/1' takes no new files or folders (No such file or directory)"),
    ("trials", ["--configs", "1x2", *TINY, "--out", "{tmp}/sweep", "--moves-dir", "/proc/sys/x"],
     "cannot create output directory '/proc/sys/x'"),
    ("trials", ["--configs", "1x2", *TINY, "--out", "{tmp}/sweep", "--moves-dir", "{in}/run.json"],
     "is a file"),
    ("render", ["plot", "{in}/run.json", "--out", "/proc/x.png"], "cannot write figure '/proc/x.png'"),
    ("render", ["plot", "{in}/run.json", "--out", "{tmp}/plot.txt"], ".txt is not a supported format"),
    ("render", ["still", "{in}", "--out", "/proc/1/x.png"], "cannot write still '/proc/1/x.png'"),
    ("render", ["still", "{in}", "--out", "{tmp}/still.txt"], ".txt is not a supported format"),
    ("terrain", ["generate", "--kind", "flat", "--out", "/proc/x.json"], "cannot write terrain file"),
    ("terrain", ["generate", "--kind", "flat", "--out", "{tmp}/x.txt"], "(use .json)"),
    ("terrain", ["show", "flat", "--out", "/proc/x.png"], "cannot write figure '/proc/x.png'"),
    ("consistency", ["--out", "/proc/x", "--trials", "1", "--repeats", "2", "--backends", "cpu"],
     "cannot create output directory '/proc/x'"),
    ("adapt", ["--out", "/proc/1/x", "--trials", "1", "-g", "1", "-p", "2"],
     "cannot create output directory '/proc/1/x'"),
]


@pytest.mark.parametrize("module, argv, says", OUTPUTS, ids=[f"{m}-{a[-1]}" for m, a, _ in OUTPUTS])
def test_an_output_that_cannot_be_written_exits_2_before_any_work(tmp_path, inputs, module, argv, says):
    given = files(tmp_path)
    args = [a.replace("{tmp}", str(tmp_path)).replace("{in}", str(inputs)) for a in argv]
    line = one_line(run(module, *args))
    assert says in line, line
    assert files(tmp_path) == given  # nothing written, nothing left behind by the checks


def test_a_refused_output_is_worded_as_its_reason(tmp_path, monkeypatch):
    import errno
    import os

    # /proc refuses a new entry with ENOENT: "not writable (No such file or directory)" contradicted
    # itself. "Not writable" is kept for what permissions or a read-only mount refuse.
    with pytest.raises(InputError, match=r"^cannot create output directory '/proc/x': '/proc' takes "
                                         r"no new files or folders \(No such file or directory\)$"):
        io.check_out_dir("/proc/x")

    def refuse(*_, code):
        raise OSError(code, os.strerror(code))

    for code, says in [(errno.EACCES, "is not writable (Permission denied)"),
                       (errno.ENOSPC, "refused it (No space left on device)")]:
        monkeypatch.setattr(io.tempfile, "mkstemp", lambda *a, **k: refuse(code=code))
        with pytest.raises(InputError, match=f"^cannot write to output directory '{tmp_path}': "
                                             f"'{tmp_path}' {says.replace('(', '.').replace(')', '.')}$"):
            io.check_out_dir(tmp_path)


def test_checking_an_output_folder_leaves_the_disk_as_it_was(tmp_path):
    assert io.check_out_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert files(tmp_path) == []
    assert io.check_out_dir(tmp_path / "a" / "b", create=True).is_dir()
    assert files(tmp_path) == ["a", "a/b"]
    with pytest.raises(InputError, match="a file is in the way"):
        (tmp_path / "f").write_text("x")
        io.check_out_dir(tmp_path / "f" / "x")


# ------------------------------------------------------------------------------------------------
# Damaged records are named


def _row(trial, algo, seconds):
    return {"key": f"2x30/flat/{trial}/{algo}", "config": "2x30", "generations": 2, "population": 30,
            "terrain": "flat", "trial": trial, "algo": algo, "finished": True, "real_seconds": seconds,
            "max_seconds": 20.0, "wall_seconds": 1.0, "stuck_events": 0, "backend": "cpu",
            "course_length": 8.0}


def _sweep_json(folder, trials=3):
    from mjx_imagine.studies.trials.grid import FORMAT

    (folder / "sweep.json").write_text(json.dumps({"format": FORMAT, "configs": ["2x30"], "terrains": [
        "flat"], "algos": ["random", "de"], "trials": trials, "seed": 0, "max_seconds": 20.0}))


def test_trials_report_names_damaged_lines_and_reports_from_the_good_ones(tmp_path):
    _sweep_json(tmp_path)
    rows = [json.dumps(_row(t, a, 5.0 + t)) for t in range(3) for a in ("random", "de")]
    rows[1] = rows[1][:50]  # truncated
    rows.insert(3, "not json")
    rows[4] = json.dumps(dict(json.loads(rows[4]), real_seconds="fast"))  # a field of the wrong kind
    (tmp_path / "trials.jsonl").write_text("\n".join(rows) + "\n" + rows[0][:20])  # a torn last line
    r = run("trials", "report", tmp_path)
    line = one_line(r, code=0)
    assert "4 damaged lines left out of the report (line 2, 4, 5, 8)" in line
    table = (tmp_path / "table.csv").read_text().splitlines()
    assert len(table) == 3 and sum(int(c.split(",")[5]) for c in table[1:]) == 4  # the 4 good runs
    assert "damaged: line 2, 4, 5, 8" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("spec, says", [(None, "sweep.json is missing"),
                                         ("{\"format\": ", "sweep.json is not valid JSON"),
                                         ("[1]", "sweep.json is not a mjx_imagine.trials/")])
def test_trials_report_names_a_missing_or_damaged_sweep_json(tmp_path, spec, says):
    if spec is not None:
        (tmp_path / "sweep.json").write_text(spec)
    (tmp_path / "trials.jsonl").write_text(
        "".join(json.dumps(_row(t, a, 5.0)) + "\n" for t in range(4) for a in ("random", "de")))
    line = one_line(run("trials", "report", tmp_path), code=0)
    assert says in line and line.endswith("the report's grid and run count come from trials.jsonl "
                                          "alone"), line
    report = (tmp_path / "report.md").read_text()
    assert says in report and "searches random, de; 4 trials" in report


@pytest.mark.parametrize("content, says", [("", "it is empty"),
                                            ("{\"key\": \"a\"\n[1, 2]\nnonsense\n",
                                             "every line is damaged (line 1, 2, 3)")])
def test_trials_report_with_no_good_line_exits_2_and_writes_nothing(tmp_path, content, says):
    (tmp_path / "trials.jsonl").write_text(content)
    line = one_line(run("trials", "report", tmp_path))
    assert "holds no run to report" in line and says in line
    assert files(tmp_path) == ["trials.jsonl"]


@pytest.mark.parametrize("content, says", [
    ('{"moves": [{"t": "soon", "x": 0.1, "real_dx": 0.1}]}', "move 1: t must be a number"),
    ('{"moves": [{"t": 1, "x": 0.1, "real_dx": 1e999}]}', "move 1: real_dx must be a number"),
    ('{"moves": [{"t": 1, "x": 0.1, "rea', "cannot read run record"),
])
def test_render_names_a_damaged_run_record(tmp_path, content, says):
    (tmp_path / "run.json").write_text(content)
    line = one_line(run("render", "plot", tmp_path, "--out", tmp_path / "plot.png"))
    assert says in line and str(tmp_path / "run.json") in line
    assert files(tmp_path) == ["run.json"]


def test_damaged_memory_and_terrain_files_are_named(tmp_path):
    huge = "9" * 400  # valid JSON; too large for a float
    memory = tmp_path / "memory.json"
    memory.write_text(f'{{"capacity": 2, "entries": [{{"rates": [0, 0, 0, 0], "real_dx": {huge}}}]}}')
    line = one_line(run("plan", "--memory-file", memory, "--out", tmp_path / "run", "-g", "1", "-p", "2",
                        "--backend", "cpu"))
    assert f"memory file '{memory}': entry 0: real_dx must be a finite number" in line
    shape = tmp_path / "terrain.json"
    shape.write_text('{"kind": "flat", "seed": 0, "length": 3, "obstacles": [{"shape": ["box"]}]}')
    line = one_line(run("terrain", "show", shape, "--out", tmp_path / "t.png"))
    assert f"terrain file '{shape}': obstacle 0: shape must be one of box, sphere" in line
    assert files(tmp_path) == ["memory.json", "terrain.json"]


# ------------------------------------------------------------------------------------------------
# Lists of names: one parser for every command, so every command words its refusal alike


@pytest.mark.parametrize("module, argv, says", [
    ("adapt", ["--terrain", "flat", "--mismatch", "gravity,mud"], "unknown mismatch mud (choose from gravity"),
    ("realtime", ["--parts", ","], "unknown part ','"),
    ("consistency", ["--modes", "full,half,quarter"], "unknown mode half, quarter (choose from full"),
])
def test_an_unknown_name_in_a_list_is_named_before_any_work(tmp_path, module, argv, says):
    out = tmp_path / "out"
    line = one_line(run(module, "--out", out, *argv))
    assert says in line and line.endswith("comma-separated)")
    assert not out.exists()


def test_a_list_of_names_keeps_its_order_and_drops_repeats():
    from mjx_imagine import cli

    assert cli.choices(" b, a,b ,", ("a", "b", "c"), "letter") == ["b", "a"]
    with pytest.raises(InputError, match="unknown letter d"):
        cli.choices("a,d", ("a", "b"), "letter")


# ------------------------------------------------------------------------------------------------
# Seeds: the same range on every command, refused with one line outside it


SEEDED = [("plan", []), ("terrain", ["generate", "--kind", "spheres", "--out", "{tmp}/t.json"]),
          ("trials", ["--out", "{tmp}/sweep"]), ("adapt", ["--out", "{tmp}/out"]),
          ("consistency", ["--out", "{tmp}/out"])]


@pytest.mark.parametrize("seed", ["-1", "99999999999999999999999", str(2**63)])
@pytest.mark.parametrize("module, argv", SEEDED, ids=[m for m, _ in SEEDED])
def test_a_seed_out_of_range_is_refused_alike_everywhere(tmp_path, capsys, module, argv, seed):
    import importlib

    main = importlib.import_module(f"mjx_imagine.cli.{module}").main
    with pytest.raises(SystemExit) as e:
        main([a.replace("{tmp}", str(tmp_path)) for a in argv] + [f"--seed={seed}"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.strip().endswith(f"argument --seed: '{seed}' must be an integer in [0, 2**63)")
    assert files(tmp_path) == []


def test_the_largest_seed_runs_and_the_trials_after_it_are_refused(tmp_path, capsys):
    from mjx_imagine import terrain
    from mjx_imagine.cli import adapt
    from mjx_imagine.config import PlanConfig

    assert terrain.generate("spheres", 2**63 - 1).seed == 2**63 - 1
    with pytest.raises(InputError, match=r"seed must be an integer in \[0, 2\*\*63\), got -1"):
        terrain.generate("spheres", -1)
    assert PlanConfig(seed=2**63 - 1).seed == 2**63 - 1
    for bad in (-1, 2**63, 1.0):  # the library takes the commands' range too
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*63\)"):
            PlanConfig(seed=bad)
    with pytest.raises(SystemExit):
        adapt.main(["--out", str(tmp_path / "out"), "--seed", str(2**63 - 2), "--trials", "3"])
    assert "with 3 trials runs past the largest seed" in capsys.readouterr().err


@pytest.mark.parametrize("module, argv", [
    ("plan", ["--backend", "cpu", "--out", "{tmp}/run"]),
    ("trials", ["--configs", "1x2", *TINY, "--out", "{tmp}/sweep"]),
])
def test_a_jax_platform_that_is_not_there_is_one_line(tmp_path, module, argv):
    import os

    # Without a CUDA build of JAX its first array raised a 31-64 line AssertionError, cpu backend too.
    r = subprocess.run([sys.executable, "-m", f"mjx_imagine.{module}",
                        *[a.replace("{tmp}", str(tmp_path)) for a in argv]], capture_output=True,
                       text=True, timeout=300, cwd=ROOT, env=dict(os.environ, JAX_PLATFORMS="bogus"))
    line = one_line(r)
    assert "error: JAX_PLATFORMS=bogus asks for a platform JAX cannot start on this machine" in line
    assert files(tmp_path) == []


# ------------------------------------------------------------------------------------------------
# --help: every option explained with its default, a description that ends its sentence, and
# words about the product alone


@pytest.mark.parametrize("module", ["plan", "trials", "adapt", "realtime", "consistency", "view"])
def test_help_explains_every_option_with_its_default(module):
    import argparse
    import importlib

    parser = importlib.import_module(f"mjx_imagine.cli.{module}").build_parser()
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._StoreTrueAction)) or a.required:
            continue
        assert a.help and "default" in a.help, (a.option_strings, a.help)
    words = parser.format_help()
    assert parser.description.rstrip().endswith((".", "?", ")")), parser.description
    assert "issue" not in words.lower() and "#" not in words


@pytest.mark.parametrize("module", ["plan", "trials", "adapt", "realtime"])
def test_a_time_cap_below_one_move_is_refused(tmp_path, capsys, module):
    import importlib

    # A run moves in one-second moves: a 0.5 s cap made a whole move and reported "time cap in 1.00".
    main = importlib.import_module(f"mjx_imagine.cli.{module}").main
    with pytest.raises(SystemExit) as e:
        main(["--max-seconds", "0.5"] + ([] if module == "plan" else ["--out", str(tmp_path / "o")]))
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.endswith(
        "argument --max-seconds: '0.5' must be a number of real seconds >= 1 (one move)"), err
    assert files(tmp_path) == []


@pytest.mark.parametrize("module", ["plan", "trials", "adapt", "realtime", "view", "consistency"])
def test_help_is_answered_without_loading_jax(module):
    # JAX takes seconds to load: --help and bad flags are answered before it. (MuJoCo, a fifth of
    # a second, may load: --robot's help lists the shipped robots, read by robot.py.)
    r = subprocess.run([sys.executable, "-c", f"import sys; from mjx_imagine.cli import {module}; "
                        f"{module}.build_parser().format_help(); print(sorted({{'jax', 'jaxlib'}} & "
                        f"set(sys.modules)))"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.stdout.strip() == "[]", r.stderr


def test_the_searches_named_before_jax_loads_are_the_searches():
    from mjx_imagine.config import ALGOS
    from mjx_imagine.planning import search

    assert tuple(search.SEARCHES) == ALGOS


# ------------------------------------------------------------------------------------------------
# The README, read as a newcomer runs it


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = text.split("```bash")[1:]
    return [line for b in blocks for line in b.split("```")[0].splitlines() if "mjx_imagine" in line]


def test_the_readme_examples_write_under_runs_or_results_never_into_shipped_files():
    import re

    outs = [re.search(r"--out (\S+)", c).group(1) for c in _readme_commands() if "--out " in c]
    assert outs and all(o.startswith(("runs/", "results/")) for o in outs), outs


def test_the_readme_states_the_terrain_files_limits_as_the_code_has_them():
    from mjx_imagine import terrain

    text = " ".join((ROOT / "README.md").read_text().split())
    assert f"at most {terrain.MAX_OBSTACLES:,}" in text
    assert f"{terrain.MIN_LENGTH:g} to {terrain.MAX_LENGTH:g} m" in text
    assert f"sizes 0.001 to {terrain.MAX_SIZE:g} m" in text and terrain.FORMAT in text
    assert all(f"`{k}`" in text for k in terrain.KINDS)

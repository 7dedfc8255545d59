import subprocess
import sys

import numpy as np
import pytest

from mjx_imagine import terrain, world


@pytest.mark.parametrize("kind", terrain.KINDS)
def test_same_seed_same_terrain_and_roundtrip(kind, tmp_path):
    a, b = terrain.generate(kind, 7), terrain.generate(kind, 7)
    assert a == b
    if kind not in ("flat",):
        assert terrain.generate(kind, 8) != a
    path = terrain.save(a, tmp_path / "t.json")
    loaded = terrain.load(path)
    assert loaded == a
    assert terrain.loads(path.read_bytes(), str(path)) == a  # a file's bytes sent to another machine
    ma, mb = world.real_world(a), world.real_world(loaded)
    for field in ("geom_type", "geom_size", "geom_pos", "geom_friction", "body_mass"):
        np.testing.assert_array_equal(getattr(ma, field), getattr(mb, field))


def test_kinds_have_their_features():
    assert all(o.shape == "sphere" for o in terrain.generate("spheres", 1).obstacles)
    assert all(o.shape == "box" for o in terrain.generate("rectangles", 1).obstacles)
    alt = terrain.generate("alternator", 1).obstacles
    ceilings = [o for o in alt if o.z - o.size[1] > 0.3]  # floating slabs: tunnels
    walls = [o for o in alt if abs(o.z - o.size[1]) < 1e-6 and 2 * o.size[1] >= 0.4]
    assert ceilings and walls
    stairs = terrain.generate("staircase", 1).obstacles
    heights = [o.z + o.size[1] for o in stairs]
    assert max(heights) > heights[0]
    for kind in terrain.KINDS:
        t = terrain.generate(kind, 3)
        assert all(o.x_extent[0] >= terrain.START_CLEARANCE - 1e-9 for o in t.obstacles)


@pytest.mark.parametrize("text, message", [
    ("not json", "not valid JSON"),
    ("[]", "JSON object"),
    ('{"kind": "flat", "seed": 0, "length": 8}', "missing obstacles"),
    ('{"kind": "lava", "seed": 0, "length": 8, "obstacles": []}', "unknown terrain kind"),
    ('{"kind": "flat", "seed": 0, "length": -3, "obstacles": []}', "length"),
    ('{"kind": "flat", "seed": 0, "length": 8, "obstacles": [{"shape": "cone", "x": 1, "z": 0, "size": [1]}]}', "shape"),
    ('{"kind": "flat", "seed": 0, "length": 8, "obstacles": [{"shape": "box", "x": 1, "z": 0, "size": [1]}]}', "2 size"),
    ('{"kind": "flat", "seed": 0, "length": 8, "obstacles": [{"shape": "sphere", "x": 1, "z": 0, "size": [-1]}]}', "out of range"),
    ('{"kind": "flat", "seed": 0, "length": 8, "obstacles": [{"shape": "sphere", "x": NaN, "z": 0, "size": [1]}]}', "finite"),
])
def test_malformed_file_refused(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(terrain.TerrainError, match=message):
        terrain.load(path)
    with pytest.raises(terrain.TerrainError, match=message):
        terrain.loads(text.encode(), str(path))


def test_bytes_that_are_not_utf8_are_refused():
    with pytest.raises(terrain.TerrainError, match="'sent.json' is not valid JSON"):
        terrain.loads(b"\xff\xfe{", "sent.json")


def test_missing_file_and_unknown_name():
    with pytest.raises(terrain.TerrainError, match="does not exist"):
        terrain.load("/nonexistent/x.json")
    with pytest.raises(terrain.TerrainError, match="unknown terrain"):
        terrain.resolve("lava")


def test_shipped_terrains_resolve_by_name():
    assert set(terrain.available()) >= set(terrain.KINDS)
    for kind in terrain.KINDS:
        assert terrain.resolve(kind).kind == kind


def run(*args):
    return subprocess.run([sys.executable, "-m", "mjx_imagine.terrain", *args],
                          capture_output=True, text=True)


def test_cli_generate_list_and_refusals(tmp_path):
    out = tmp_path / "x.json"
    r = run("generate", "--kind", "rectangles", "--seed", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert terrain.load(out) == terrain.generate("rectangles", 3)
    before = out.read_text()
    r = run("generate", "--kind", "spheres", "--seed", "1", "--out", str(out))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "exists" in r.stderr
    assert out.read_text() == before
    r = run("generate", "--kind", "lava", "--out", str(tmp_path / "y.json"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "y.json").exists()
    r = run("list")
    assert r.returncode == 0 and all(k in r.stdout for k in terrain.KINDS)
    assert "Traceback" not in r.stderr and "warp" not in r.stdout + r.stderr


@pytest.mark.parametrize("kind", terrain.KINDS)
def test_every_length_a_generator_accepts_gives_a_loadable_course_its_obstacles_on_it(kind, tmp_path):
    lo = terrain.MIN_GENERATED[kind]
    for length in (lo, lo + 0.37, 12.0, terrain.MAX_LENGTH):
        for seed in range(3):
            t = terrain.generate(kind, seed, length=length)
            assert terrain.load(terrain.save(t, tmp_path / "t.json")) == t  # the file format agrees
            for o in t.obstacles:  # clear of the start, centred before the finish
                assert o.x_extent[0] >= terrain.START_CLEARANCE - 1e-4 and o.x < t.length, (length, o)


@pytest.mark.parametrize("kind", terrain.KINDS)
def test_a_length_no_course_fits_is_refused_with_one_line(kind):
    lo = terrain.MIN_GENERATED[kind]
    for length in (lo - 0.01, 0.5, terrain.MAX_LENGTH * 1.5, float("nan")):
        with pytest.raises(terrain.TerrainError, match=f"{kind} course must be {lo:g} to 1000 m long"):
            terrain.generate(kind, 0, length=length)


def test_trials_and_realtime_refuse_a_length_a_kind_cannot_have(tmp_path):
    from mjx_imagine.cli import realtime, trials

    for main, argv in ((trials.main, ["--terrains", "flat,spheres", "--length", "1.5"]),
                       (realtime.main, ["--terrains", "flat,alternator", "--length", "2.5"])):
        out = tmp_path / main.__module__
        r = subprocess.run([sys.executable, "-c", f"import sys; from {main.__module__} import main; "
                            f"sys.exit(main(sys.argv[1:]))", "--out", str(out), *argv],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1 and "--length: a" in r.stderr and "course must be" in r.stderr
        assert not out.exists()

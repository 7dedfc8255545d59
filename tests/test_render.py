"""The headless renderer: frames drawn where the model says, ghosts, videos, terrain figures, run plots."""

import json
import subprocess
import sys

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from mjx_imagine import terrain, world
from mjx_imagine.render import figures, raster, video

CHASSIS_RGB = np.array([0.85, 0.3, 0.2]) * 255  # models/tumblebot.xml
BACKGROUND_RGB = np.array(raster.BACKGROUND) * 255


def close_to(pixel, rgb, tol=6.0):
    return bool(np.all(np.abs(np.asarray(pixel, float) - rgb) <= tol))


@pytest.fixture(scope="module")
def flat_world():
    t = terrain.generate("flat", 0, length=3.0)
    real = world.real_world(t)
    return t, real, world.imagination_model(t), world.start(real)


def chassis_centre(model, qpos):
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return data.xpos[model.body("chassis").id].copy()


def test_frame_size_and_the_chassis_is_where_the_model_says(flat_world):
    _, model, _, data = flat_world
    r = raster.Renderer(model, (320, 200))
    for dx, pitch in [(0.0, 0.0), (0.7, 0.0), (-0.4, 0.9), (1.3, -2.5)]:
        q = data.qpos.copy()
        q[0] += dx
        q[2] = pitch
        img = r.frame(q, time=1.0)
        assert img.shape == (200, 320, 3) and img.dtype == np.uint8
        c = chassis_centre(model, q)
        col, row = r.project(c[0], c[2], camera_x=c[0])
        assert close_to(img[int(row), int(col)], CHASSIS_RGB), (dx, pitch, img[int(row), int(col)])
        # Half a metre above the chassis there is nothing but sky; half a metre below z = 0, ground.
        col, row = r.project(c[0], c[2] + 0.5, camera_x=c[0])
        assert close_to(img[int(row), int(col)], BACKGROUND_RGB)
        col, row = r.project(c[0] + 0.3, -0.1, camera_x=c[0])
        assert close_to(img[int(row), int(col)], np.array([0.8, 0.8, 0.78]) * 255)


def test_a_fixed_window_moves_the_drawing_with_qpos(flat_world):
    _, model, _, data = flat_world
    frame = lambda q: raster.render_frame(model, q, (400, 150), x_range=(-1.0, 3.0))  # noqa: E731
    q = data.qpos.copy()
    a = frame(q)
    q[0] += 1.0
    b = frame(q)
    scale = 400 / 4.0
    red = lambda img: np.nonzero(np.all(np.abs(img.astype(float) - CHASSIS_RGB) < 6, axis=2))[1]  # noqa: E731
    assert len(red(a)) > 100
    assert abs(red(b).mean() - red(a).mean() - scale) < 1.0


def test_any_mjcf_draws_from_its_geoms():
    xml = """
    <mujoco>
      <worldbody>
        <geom type="plane" size="5 1 0.1" rgba="0 0.5 0 1"/>
        <geom type="box" pos="1 0 0.5" euler="0 30 0" size="0.3 0.2 0.1" rgba="0 0 1 1"/>
        <body name="chassis" pos="-0.5 0 0.6">
          <joint type="slide" axis="1 0 0"/>
          <geom type="ellipsoid" size="0.3 0.2 0.1" rgba="1 0 0 1"/>
          <geom type="cylinder" fromto="0 0 -0.15 0 0 -0.5" size="0.05" rgba="1 1 0 1"/>
        </body>
      </worldbody>
    </mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    r = raster.Renderer(model, (400, 200), x_range=(-1.5, 2.5), z_bottom=-0.5)
    img = r.frame(np.zeros(1))
    at = lambda x, z: img[int(r.project(x, z)[1]), int(r.project(x, z)[0])]  # noqa: E731
    assert close_to(at(-0.5, 0.6), [255, 0, 0])  # the ellipsoid's centre
    assert close_to(at(-0.5 + 0.25, 0.6), [255, 0, 0])  # inside its long axis
    assert close_to(at(-0.5, 0.6 + 0.15), BACKGROUND_RGB)  # beyond its short axis
    assert close_to(at(-0.5, 0.3), [255, 255, 0])  # the cylinder
    assert close_to(at(0.5, -0.25), [0, 127, 0])  # the ground
    # The box is pitched by 30 degrees: a point along its rotated long axis is blue, along world x not.
    axis = np.array([np.cos(np.pi / 6), -np.sin(np.pi / 6)]) * 0.25  # MuJoCo's +y rotation: x -> -z
    assert close_to(at(1 + axis[0], 0.5 + axis[1]), [0, 0, 255])
    assert close_to(at(1.0, 0.5 + 0.2), BACKGROUND_RGB)


def fake_move(model, data, k, p=6, rng=None):
    """(50, nq) real qpos creeping forward and (p, 50, nq) ghosts spread around it."""
    rng = rng or np.random.default_rng(k)
    real = np.repeat(data.qpos[None], 50, axis=0)
    real[:, 0] += 0.2 * k + np.linspace(0.0, 0.2, 50)
    ghosts = np.repeat(real[None], p, axis=0)
    ghosts[:, :, 0] += rng.normal(0, 0.3, (p, 1))
    ghosts[:, :, 2] += rng.normal(0, 0.4, (p, 1))
    ghosts[2, 20:] = np.nan  # an exploded imagined robot is skipped, not drawn
    return real, ghosts


def test_ghosts_show_the_fittest_opaque_above_the_real_world(flat_world):
    _, real, imagined, data = flat_world
    real_frames, ghosts = fake_move(real, data, 0)
    stacked = raster.Stacked(real, imagined, (320, 240))
    img = stacked.frame(real_frames[30], ghosts[:, 30], 4, time=0.62)
    assert img.shape == (240, 320, 3)
    camera = stacked.real.chassis_x(real_frames[30])
    c = chassis_centre(imagined, ghosts[4, 30])
    col, row = stacked.imagined.project(c[0], c[2], camera_x=camera)
    assert close_to(img[int(row), int(col)], np.array(raster.FITTEST_RGB) * 255)
    # The real robot is drawn in the lower panel, in its own colours.
    c = chassis_centre(real, real_frames[30])
    col, row = stacked.real.project(c[0], c[2], camera_x=camera)
    assert close_to(img[stacked.top + int(row), int(col)], CHASSIS_RGB)
    # A lone translucent ghost: neither background nor its opaque colour.
    lone = raster.Renderer(imagined, (320, 120)).draw(None, camera_x=camera, ghosts=ghosts[[0], 30])
    c = chassis_centre(imagined, ghosts[0, 30])
    col, row = raster.Renderer(imagined, (320, 120)).project(c[0], c[2], camera_x=camera)
    pixel = raster.to_uint8(lone)[int(row), int(col)].astype(float)
    expected = (1 - raster.GHOST_ALPHA) * BACKGROUND_RGB + raster.GHOST_ALPHA * CHASSIS_RGB
    assert close_to(pixel, expected, tol=4)


def test_video_recorder_writes_the_expected_frames(flat_world, tmp_path, capsys):
    _, real, imagined, data = flat_world
    recorder = video.VideoRecorder(real, imagined, tmp_path / "run.gif", every=2, size=(160, 120))
    for k in range(5):  # moves 0, 2 and 4 are kept; move 2 had no imagination (a recovery move)
        real_frames, ghosts = fake_move(real, data, k)
        recorder.add_move(real_frames, None if k == 2 else ghosts, None if k == 2 else 1, t0=float(k))
    assert recorder.moves == 3 and recorder.frames == 150
    path = recorder.close()
    assert path == recorder.path == tmp_path / "run.gif" and path.exists()
    frames = iio.imread(path, index=None)
    assert frames.shape == (150, 120, 160, 3)
    assert iio.immeta(path, index=0)["duration"] == 20  # 50 frames per second of simulated time
    assert "150/150" in capsys.readouterr().err
    assert not list(tmp_path.glob(".*tmp*"))


def test_video_recorder_in_a_directory_picks_mp4_or_gif(flat_world, tmp_path):
    _, real, imagined, data = flat_world
    recorder = video.VideoRecorder(real, imagined, tmp_path, size=(96, 64), progress=False)
    real_frames, ghosts = fake_move(real, data, 0)
    recorder.add_move(real_frames[:10], ghosts[:, :10], 0)
    path = recorder.close()
    assert path.name == ("run.mp4" if video.has_ffmpeg() else "run.gif")
    assert iio.imread(path, index=None).shape[0] == 10
    with pytest.raises(ValueError):
        recorder.add_move(real_frames, ghosts[:, :10], 0)  # ghosts must match the real frames


def count_panels(png) -> int:
    """Panels = separate bands of rows with a long run of sky (the renderer's background colour)."""
    img = iio.imread(png)[..., :3].astype(float)
    sky = np.all(np.abs(img - BACKGROUND_RGB) < 2, axis=2).sum(axis=1) > 0.3 * img.shape[1]
    return int(np.sum(sky[1:] & ~sky[:-1]) + sky[0])


def test_terrain_figure_has_one_panel_per_terrain(tmp_path):
    terrains = [terrain.generate(k, 0) for k in terrain.KINDS]
    info = figures.terrain_figure(terrains, tmp_path / "fig3.png")
    assert info["panels"] == 5 and info["layout"] == (5, 1)
    img = iio.imread(tmp_path / "fig3.png")
    assert img.shape[1::-1] == info["size"]
    assert count_panels(tmp_path / "fig3.png") == 5


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mjx_imagine.terrain", *args],
                          capture_output=True, text=True, timeout=120)


def test_terrain_show_all_writes_five_panels(tmp_path):
    out = tmp_path / "all.png"
    r = run_cli("show", "--all", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert out.exists() and count_panels(out) == 5


def test_terrain_show_refuses_a_malformed_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "flat", "seed": 0, "length": 3.0, "obstacles": [{"shape": "cone"}]}')
    r = run_cli("show", str(bad), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x.png").exists()


def fake_run(n=30, seed=0):
    rng = np.random.default_rng(seed)
    moves, x = [], 0.0
    for i in range(n):
        recovery = 10 <= i < 15
        imagined = None if recovery else float(rng.uniform(0.0, 0.4))
        real_dx = float(rng.normal(0, 0.1)) if recovery else imagined + float(rng.normal(0, 0.05))
        x += real_dx
        moves.append({"t": i + 1.0, "kind": "recovery" if recovery else "plan", "rates": [0.0] * 4,
                      "imagined_dx": imagined, "real_dx": real_dx, "x": x, "z": 0.7, "pitch": 0.0,
                      "sector": "right", "stuck": i == 9})
    return {"terrain": "spheres", "algo": "de", "finished": True, "real_seconds": float(n),
            "stuck_events": 1, "moves": moves}


def test_run_plot(tmp_path):
    record = json.loads(json.dumps(fake_run()))  # as read back from run.json
    info = figures.run_plot(record, tmp_path / "run.png")
    assert info["moves"] == 30 and info["planned"] == 25
    planned = [m for m in record["moves"] if m["imagined_dx"] is not None]
    assert info["mean_abs_error"] == pytest.approx(
        np.mean([abs(m["imagined_dx"] - m["real_dx"]) for m in planned]))
    assert iio.imread(tmp_path / "run.png").shape[0] > 400
    empty = figures.run_plot({"terrain": "flat", "algo": "random", "finished": False, "moves": []},
                            tmp_path / "empty.png")
    assert empty["moves"] == 0 and (tmp_path / "empty.png").exists()


def test_run_plot_leaves_the_guards_marker_out_and_marks_those_moves(tmp_path):
    from mjx_imagine import constants
    from mjx_imagine.planning.episode import fidelity

    record = json.loads(json.dumps(fake_run()))
    for i in (3, 20):  # every imagined robot of these cycles was flagged by the guards
        record["moves"][i]["imagined_dx"] = constants.WORST_FITNESS
    good = [m for i, m in enumerate(record["moves"]) if m["imagined_dx"] is not None and i not in (3, 20)]
    info = figures.run_plot(record, tmp_path / "run.png")
    assert info["planned"] == 23 and info["flagged"] == 2
    assert info["mean_abs_error"] < 1.0 and info["mean_abs_error"] == pytest.approx(
        np.mean([abs(m["imagined_dx"] - m["real_dx"]) for m in good]))
    assert info["mean_abs_error"] == pytest.approx(fidelity(record["moves"])["mean_abs_dx_error"])


def test_render_command_plots_a_run_and_takes_a_still(flat_world, tmp_path):
    (tmp_path / "run.json").write_text(json.dumps(fake_run()))
    _, real, imagined, data = flat_world
    recorder = video.VideoRecorder(real, imagined, tmp_path / "run.gif", size=(96, 64), progress=False)
    for k in range(2):
        recorder.add_move(*fake_move(real, data, k), 0, t0=float(k))
    recorder.close()
    cmd = [sys.executable, "-m", "mjx_imagine.render"]
    r = subprocess.run([*cmd, "plot", str(tmp_path), "--out", str(tmp_path / "plot.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and (tmp_path / "plot.png").exists(), r.stderr
    r = subprocess.run([*cmd, "still", str(tmp_path), "--time", "1.5", "--out", str(tmp_path / "s.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert iio.imread(tmp_path / "s.png").shape == (64, 96, 3)
    assert np.array_equal(iio.imread(tmp_path / "s.png"), iio.imread(tmp_path / "run.gif", index=74))
    for bad in (["still", str(tmp_path), "--time", "9", "--out", str(tmp_path / "t.png")],
                ["plot", str(tmp_path / "run.gif"), "--out", str(tmp_path / "t.png")]):
        r = subprocess.run([*cmd, *bad], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not (tmp_path / "t.png").exists()


def test_a_short_planned_run_with_video(tmp_path):
    """plan --video: every kept move is 50 frames, beside run.json, which names the file."""
    r = subprocess.run([sys.executable, "-m", "mjx_imagine.plan", "--terrain", "flat", "--algo", "random",
                        "-g", "1", "-p", "4", "--max-seconds", "3", "--backend", "cpu", "--quiet",
                        "--out", str(tmp_path), "--video", "--video-every", "2"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    record = json.loads((tmp_path / "run.json").read_text())
    video = tmp_path / record["video"]
    assert video.name in ("run.mp4", "run.gif") and video.exists()
    kept = len(record["moves"][::2])
    # counted frame by frame: an mp4's properties give no frame count (inf) with imageio's ffmpeg plugin
    assert sum(1 for _ in iio.imiter(video)) == 50 * kept

"""Animations: frame size and count, real-time frame times, the first frame shows the
initial tilt, GIF/MP4 written and readable, the .npz and log-CSV sources, errors."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

import mwip
from mwip.cli import main
from mwip.control import DSCNDO, LQR, ZeroController
from mwip.errors import ParameterError
from mwip.studies.reproduce import save_trajectories
from mwip.viz import animation
from mwip.viz.animation import BODY_COLOR, animate, frame_times, gif_fps, trajectory

CASE = mwip.CASES["case0"]
SIZE = (320, 200)


def _run(tilt=0.05, duration=2.0, controller=None, **kw):
    scenario = mwip.paper_protocol().replace(duration=duration).scenario(CASE)
    scenario = scenario.replace(initial_state=(0, tilt, 0, 0, 0, 0), **kw)
    return mwip.simulate(controller or DSCNDO(CASE.nominal), scenario)


@pytest.fixture(scope="module")
def result():
    return _run()


@pytest.mark.parametrize(("fps", "speed", "count"), [(10, 1.0, 21), (5, 2.0, 6), (4, 0.5, 17)])
def test_frames_have_the_size_and_count_of_real_time_playback(result, fps, speed, count):
    anim = animate(result, fps=fps, speed=speed, size=SIZE)
    assert len(anim) == count
    np.testing.assert_allclose(np.diff(anim.times), speed / fps)
    frames = list(anim.frames())
    assert len(frames) == count
    assert all(f.shape == (SIZE[1], SIZE[0], 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[-1])  # something moves


def test_frame_times_and_gif_rates():
    np.testing.assert_allclose(frame_times(1.0, 10), np.arange(11) / 10)
    assert gif_fps(10) == 10 and gif_fps(25) == 25 and gif_fps(15) == pytest.approx(100 / 7)
    with pytest.raises(ParameterError, match="fps = 0"):
        gif_fps(0)


def _is_body(pixel) -> bool:
    target = np.array([int(BODY_COLOR[i : i + 2], 16) for i in (1, 3, 5)])
    return bool(np.all(np.abs(pixel.astype(int) - target) <= 12))


@pytest.mark.parametrize("tilt", [0.35, -0.25])
def test_first_frame_shows_the_initial_tilt(tilt):
    res = _run(tilt=tilt, duration=0.5, controller=ZeroController())
    anim = animate(res, size=(480, 300))
    frame = anim.frame(0)
    length = np.linalg.norm(anim.body_line(0.0)[1])

    def pixels(angle):
        pts = [
            (f * length * math.sin(angle), f * length * math.cos(angle))
            for f in np.linspace(0.75, 0.95, 5)
        ]  # fmt: skip  (above the wheel)
        px = np.round(anim.data_to_pixel(anim.side_ax, pts)).astype(int)
        return [frame[row, col] for col, row in px]

    assert all(_is_body(p) for p in pixels(tilt)), "body not drawn at the initial tilt"
    assert not any(_is_body(p) for p in pixels(-tilt)), "body drawn at the mirrored tilt"
    assert not any(_is_body(p) for p in pixels(0.0)), "body drawn upright"


def test_gif_is_written_and_readable(result, tmp_path):
    from PIL import Image

    path = animate(result, tmp_path / "run.gif", fps=10, size=SIZE)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == SIZE
        assert im.n_frames == 21
        assert im.info["duration"] == 100  # ms: 10 frames/s of 0.1 s of run = real time
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
    assert first.shape == (SIZE[1], SIZE[0], 3)
    assert not list(tmp_path.glob(".*part"))


def test_mp4_is_written(result, tmp_path):
    imageio_ffmpeg = pytest.importorskip(
        "imageio_ffmpeg", reason="MP4 needs imageio-ffmpeg: pip install 'mwip[video]'"
    )
    path = animate(result, tmp_path / "run.mp4", fps=10, size=SIZE)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == SIZE
    assert sum(1 for _ in reader) == 21


def test_npz_source_is_the_run(result, tmp_path):
    other = _run(tilt=0.02)
    path = tmp_path / "trajectories.npz"
    save_trajectories(path, {("case0", "dscndo"): result, ("case0", "other"): other})
    tr = trajectory(path, case="case0", controller="dscndo")
    np.testing.assert_allclose(tr.theta, result.theta)
    np.testing.assert_allclose(tr.time, result.time)
    np.testing.assert_allclose(tr.speed, result.forward_speed, atol=1e-12)
    with pytest.raises(ParameterError, match="holds 2 runs; choose one"):
        trajectory(path)
    with pytest.raises(ParameterError, match="no run case0/lqr"):
        trajectory(path, case="case0", controller="lqr")


def _write_log(res, path, cpr):
    """A log in the identification format, from a simulation (true motor angles)."""
    p = res.scenario.params
    k = p.b / p.r
    s = res.state[:-1]
    res_rad = 2 * math.pi / cpr
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "u_r", "u_l", "enc_r", "enc_l", "gyro", "tilt"])
        for i, row in enumerate(s):
            phi_r = row[0] + k * row[2] - row[1]
            phi_l = row[0] - k * row[2] - row[1]
            w.writerow([res.time[i], *res.torque[i], math.floor(phi_r / res_rad),
                        math.floor(phi_l / res_rad), row[4], row[1]])  # fmt: skip


def test_log_source_reconstructs_tilt_wheel_angle_and_yaw(tmp_path):
    # The LQR has no yaw-angle feedback: the yaw push leaves the robot turned.
    res = _run(duration=3.0, controller=LQR.design(CASE.nominal, sampling_period=0.005),
               sensors=mwip.SensorModel.ideal(),
               disturbance=(mwip.Pulse(0.5, 0.7, (0.0, 0.0, 0.3)),))  # fmt: skip
    path = tmp_path / "log.csv"
    cpr = 4096
    _write_log(res, path, cpr)
    tr = trajectory(path, counts_per_rev=cpr)
    n = len(tr.time)
    p = CASE.plant
    quantum = 2 * math.pi / cpr
    np.testing.assert_allclose(tr.theta, res.theta[:n], atol=1e-12)
    assert np.max(np.abs(tr.psi - res.psi[:n])) <= quantum
    assert np.max(np.abs(tr.alpha - res.alpha[:n])) <= p.r / (2 * p.b) * quantum
    assert np.max(np.abs(res.alpha)) > 20 * quantum  # the yaw push turned it
    # Dead-reckoned path within a few millimetres over 3 s.
    assert np.max(np.hypot(tr.x - res.x[:n], tr.y - res.y[:n])) < 5e-3
    assert len(list(animate(tr, size=SIZE, fps=5).frames())) == 15


def test_bad_log_and_sources_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u_r,u_l,enc_r,gyro,tilt\n0,0,0,0,0,0\n")
    with pytest.raises(ParameterError, match="missing log column.*enc_l"):
        trajectory(bad, counts_per_rev=1024)
    with pytest.raises(ParameterError, match="counts_per_rev"):
        trajectory(bad)
    with pytest.raises(ParameterError, match="no such file"):
        trajectory(tmp_path / "missing.npz")
    with pytest.raises(ParameterError, match="cannot animate a int"):
        trajectory(3)
    with pytest.raises(ParameterError, match="speed = -1"):
        animate(_run(duration=0.2), speed=-1)


def test_cli_animate_writes_a_gif_and_fails_in_one_line(tmp_path, result, capsys):
    npz = tmp_path / "trajectories.npz"
    save_trajectories(npz, {("case0", "dscndo"): result})
    out = tmp_path / "run.gif"
    assert main(["animate", str(npz), "--out", str(out), "--fps", "5",
                 "--width", "240", "--height", "160"]) == 0  # fmt: skip
    assert out.stat().st_size > 0 and "11 frames" in capsys.readouterr().out
    assert main(["animate", str(npz), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mwip animate: error:") and "--force" in err and "\n" not in err
    assert main(["animate", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_plots_reexports_animate():
    from mwip.viz import figures as plots

    assert plots.animate is animation.animate


def test_reproduce_writes_one_gif_per_case_when_asked(tmp_path):
    from PIL import Image

    from mwip.studies.reproduce import reproduce

    proto = mwip.paper_protocol().replace(duration=1.0, pushes=())
    study = reproduce(tmp_path / "study", protocol=proto, figures=False, animations=True)
    gifs = sorted(p.name for p in study.files if p.suffix == ".gif")
    assert gifs == [f"anim_{c}.gif" for c in mwip.CASES]
    with Image.open(tmp_path / "study" / "anim_case2.gif") as im:
        assert im.n_frames == 11 and im.size == (480, 300)
    assert "animation time:" in (tmp_path / "study" / "run_info.txt").read_text()
    plain = reproduce(tmp_path / "plain", protocol=proto, figures=False)
    assert not [p for p in plain.files if p.suffix == ".gif"]


def test_animating_leaves_pyplot_alone(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, mwip\n"
        "from mwip.viz.figures import animate\n"
        "assert 'matplotlib' not in sys.modules\n"
        "from mwip.control import DSCNDO\n"
        "r = mwip.simulate(DSCNDO(), duration=0.3)\n"
        f"animate(r, {str(tmp_path / 'r.gif')!r}, size=(160, 100))\n"
        "assert 'matplotlib' in sys.modules and 'matplotlib.pyplot' not in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "r.gif").stat().st_size > 1000


@pytest.mark.parametrize("damage, message", [
    ("truncate", "final_state must be 8 finite numbers"),
    ("short column", "has shape"),
    ("nan tilt", "theta is not finite at sample 2"),
    ("drop column", "lacks the column"),
])  # fmt: skip
def test_a_damaged_trajectories_file_is_refused_in_one_line(result, tmp_path, damage, message):
    good = tmp_path / "trajectories.npz"
    save_trajectories(good, {("case0", "dscndo"): result})
    data = dict(np.load(good))
    if damage == "truncate":  # every array cut to 5 entries, as a file cut short
        data = {k: v[:5] for k, v in data.items()}
    elif damage == "short column":
        data["case0/dscndo/x"] = data["case0/dscndo/x"][:-3]
    elif damage == "nan tilt":
        data["case0/dscndo/theta"] = data["case0/dscndo/theta"].copy()
        data["case0/dscndo/theta"][2] = np.nan
    else:
        del data["case0/dscndo/u_l"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    with pytest.raises(ParameterError, match=message):
        trajectory(bad)


def test_too_many_frames_are_refused_before_drawing(result, tmp_path, monkeypatch, capsys):
    from mwip.errors import ResourceError
    from mwip.viz.animation import MAX_FRAMES, frame_count

    assert frame_count(2.0, 10, 1.0) == len(frame_times(2.0, 10, 1.0)) == 21
    head = "speed = 1e-06, fps = 10: 2 s of run would be 20000001 frames, "
    head += f"more than the {MAX_FRAMES} allowed"
    with pytest.raises(ResourceError, match=head) as info:
        animate(result, fps=10, speed=1e-6, size=SIZE)
    message = str(info.value)
    assert "\n" not in message and "speed >= 0.00201" in message and "fps <= 0.0049" in message
    # The bounds it names are allowed.
    assert len(animate(result, fps=10, speed=0.00201, size=SIZE)) <= MAX_FRAMES
    # A GIF is also held to the memory limit, still before drawing a frame.
    monkeypatch.setenv("MWIP_MAX_MEMORY", str(20 * SIZE[0] * SIZE[1] * 8))
    monkeypatch.setattr(animation.RobotAnimation, "frame", lambda self, i: pytest.fail("drew"))
    with pytest.raises(ResourceError, match=r"21 frames, more than the 20 allowed \(a GIF"):
        animate(result, tmp_path / "run.gif", fps=10, size=SIZE)
    assert not (tmp_path / "run.gif").exists()
    # The CLI says it in one line.
    npz = tmp_path / "trajectories.npz"
    save_trajectories(npz, {("case0", "dscndo"): result})
    assert main(["animate", str(npz), "--out", str(tmp_path / "a.gif"), "--speed", "1e-6"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mwip animate: error: speed = 1e-06") and "\n" not in err


# --------------------------------------------------------------------------------------
# A log's TOML, a run's own CSV, damaged sources; through the command line as a user meets them


def _log_with_toml(tmp_path, cpr=4096, name="log.csv"):
    from mwip.identify import log_from_result, write_log

    sensors = mwip.SensorModel(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=cpr)
    res = _run(duration=2.5, sensors=sensors)
    path = tmp_path / name
    write_log(log_from_result(res, name=name), path)
    return res, path


def test_a_logs_toml_gives_the_encoders_and_the_robot(tmp_path):
    res, path = _log_with_toml(tmp_path)
    assert "encoder_cpr = 4096" in path.with_suffix(".toml").read_text()
    tr = trajectory(path)  # no counts_per_rev: the TOML's
    n = len(tr.time)
    quantum = 2 * math.pi / 4096
    assert np.max(np.abs(tr.psi - res.psi[:n])) <= quantum  # 1024 would make it 4x
    assert np.max(np.abs(res.psi)) > 50 * quantum
    assert tr.torque_limit == res.scenario.torque_limit
    toml = path.with_suffix(".toml")
    toml.write_text(toml.read_text().replace("r = 0.05", "r = 0.06"))
    assert trajectory(path).params.r == 0.06  # the log's measured radius
    with pytest.raises(ParameterError, match="says encoder_cpr = 4096"):
        trajectory(path, counts_per_rev=1024)


def test_a_runs_csv_and_damaged_sources(tmp_path, result):
    from _cli_helpers import run, snapshot

    done = run("simulate", "--case", "case0", "--controller", "dscndo", "--duration", "1",
               "--csv", "run.csv", "--animate", "run.gif", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "wrote run.gif" in done.stdout
    from PIL import Image

    with Image.open(tmp_path / "run.gif") as im:
        assert im.size == (640, 400) and im.n_frames == 11  # 1 s at 10 frames/s
    done = run("animate", "run.csv", "--out", "again.gif", "--width", "320", "--height",
               "200", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    tr = trajectory(tmp_path / "run.csv")
    res = mwip.simulate(DSCNDO(CASE.nominal),
                        mwip.paper_protocol().scenario(CASE).replace(duration=1.0))  # fmt: skip
    n = len(tr.time)
    np.testing.assert_allclose(tr.theta, res.theta[:n], rtol=1e-8, atol=1e-12)  # %.9g
    np.testing.assert_allclose(tr.x, res.x[:n], rtol=1e-8, atol=1e-12)
    # Damaged sources, clashing outputs: exit 2, one line, nothing changed.
    _, log = _log_with_toml(tmp_path, name="log.csv")
    text = log.read_text().splitlines()
    cells = text[5].split(",")
    cells[-1] = "nan"
    (tmp_path / "nan.csv").write_text("\n".join([*text[:5], ",".join(cells), *text[6:]]) + "\n")
    (tmp_path / "nan.toml").write_bytes(log.with_suffix(".toml").read_bytes())
    npz = tmp_path / "trajectories.npz"
    save_trajectories(npz, {("case0", "dscndo"): result})
    (tmp_path / "cut.npz").write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    cases = [
        (("animate", "nan.csv"), "tilt"),
        (("animate", "cut.npz"), "not a complete .npz"),
        (("animate", "log.csv", "--cpr", "1024"), "says encoder_cpr = 4096"),
        (("animate", "run.csv", "--out", "run.csv"), "must end in .gif or .mp4"),
        (("animate", "log.csv", "--out", "log.toml"), "must end in .gif or .mp4"),
        (("simulate", "--case", "case0", "--controller", "dscndo", "--csv", "a.csv",
          "--animate", "a.csv"), "must end in .gif or .mp4"),
        (("simulate", "--case", "case0", "--controller", "dscndo", "--animate", "run.gif"),
         "already exists"),
    ]  # fmt: skip
    before = snapshot(tmp_path)
    for args, words in cases:
        done = run(*args, cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, (args, done.stderr)
        assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
        assert words in lines[0], (args, lines[0])
    assert snapshot(tmp_path) == before

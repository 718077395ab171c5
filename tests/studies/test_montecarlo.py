"""Monte Carlo study: draws, the batch fast path, determinism, resume, inputs, CLI."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mwip import RobotParams, run_metrics, simulate
from mwip.errors import OutputExistsError, SchedulerError
from mwip.plant.cases import CHASSIS
from mwip.sim.protocol import asbuilt_protocol, make_controller
from mwip.studies import montecarlo as mc
from mwip.studies.montecarlo import chunk, execute, store

CTRLS = ("lqr-paper", "dsc", "dscndo")
#: The study every executor must reproduce: 10 runs of CTRLS, seed 7.
SPEC = mc.MonteCarloSpec(n=10, controllers=CTRLS, seed=7)


def on(workers=None, **kwargs) -> mc.Execution:
    return mc.Execution(workers=workers, **kwargs)


def dsc_study(n: int, seed: int = 0) -> mc.MonteCarloSpec:
    return mc.MonteCarloSpec(n=n, controllers=("dsc",), seed=seed)


@pytest.fixture(scope="module")
def reference_table() -> mc.MonteCarloTable:
    """10 runs, serial, in memory: what every other executor must reproduce."""
    return mc.run(SPEC, execution=on(1, chunk_size=10))


# --- the draw --------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    index=st.integers(0, 10**6),
    seed=st.integers(0, 2**32),
    perturb=st.sampled_from([0.0, 0.05, 0.2, 0.5, 0.9, 0.99]),
    slope_range=st.sampled_from([0.0, 3.0, 10.0]),
)
def test_draw_stays_in_range_and_physical(index, seed, perturb, slope_range):
    d = mc.draw_run(index, seed=seed, perturb=perturb, slope_range=slope_range)
    assert set(d.factors) == set(mc.PERTURBED)
    for name, f in d.factors.items():
        assert 1.0 - perturb <= f <= 1.0 + perturb, name
    assert mc.PAYLOAD_MASS[0] <= d.payload_mass <= mc.PAYLOAD_MASS[1]
    assert mc.PAYLOAD_HEIGHT[0] <= d.payload_height <= mc.PAYLOAD_HEIGHT[1]
    assert -slope_range <= d.slope_deg <= slope_range
    p, ref = d.plant, RobotParams.reference()
    # Wheel parameters are scaled directly; the body is the scaled chassis plus payload.
    for name in ("mw", "r", "b", "Iwa", "Iwd", "Dw", "Db"):
        assert getattr(p, name) == pytest.approx(getattr(ref, name) * d.factors[name])
    assert p.g == ref.g
    assert p.mb == pytest.approx(CHASSIS.mass * d.factors["mb"] + d.payload_mass)
    assert p.Izz == pytest.approx(CHASSIS.Izz * d.factors["Izz"])
    # Physically valid: rigid-body triangle inequalities, a wheel no "wider" than a disc
    # and no mass outside its radius.
    tol = 1 + 1e-9
    assert p.Ixx <= (p.Iyy + p.Izz) * tol and p.Iyy <= (p.Ixx + p.Izz) * tol
    assert p.Izz <= (p.Ixx + p.Iyy) * tol
    assert p.Iwa <= 2 * p.Iwd * tol and p.Iwa <= p.mw * p.r**2 * tol


def test_draw_is_a_function_of_seed_and_index_only():
    a = mc.draw_run(5, seed=3, perturb=0.2, slope_range=4.0)
    assert a == mc.draw_run(5, seed=3, perturb=0.2, slope_range=4.0)
    assert a.plant != mc.draw_run(6, seed=3, perturb=0.2, slope_range=4.0).plant
    assert a.plant != mc.draw_run(5, seed=4, perturb=0.2, slope_range=4.0).plant
    # Payload, slope and noise come first in the stream: the same for any perturbation.
    b = mc.draw_run(5, seed=3, perturb=0.4, slope_range=4.0)
    assert (b.noise_seed, b.payload_mass, b.slope_deg) == (
        a.noise_seed,
        a.payload_mass,
        a.slope_deg,
    )
    assert b.plant != a.plant
    # p = 0: the chassis and wheels are the reference's exactly.
    z = mc.draw_run(5, seed=3, perturb=0.0)
    assert all(f == 1.0 for f in z.factors.values())
    assert z.plant.r == RobotParams.reference().r and z.slope_deg == 0.0


def test_redraw_keeps_factors_uniform_over_the_valid_region():
    # The reference wheel is a thin disc (Iwa = 2 Iwd), so a valid draw needs
    # f_Iwa <= f_Iwd: the accepted pairs fill that half of the square, not a line on it.
    draws = [mc.draw_run(i, seed=1, perturb=0.2) for i in range(400)]
    fa = np.array([d.factors["Iwa"] for d in draws])
    fd = np.array([d.factors["Iwd"] for d in draws])
    assert np.all(fa <= fd * (1 + 1e-12))
    assert np.mean(np.isclose(fa, fd, rtol=1e-9)) < 0.01
    assert np.mean(fa) < 1.0 < np.mean(fd)


# --- the fast path equals simulate() + run_metrics() ------------------------------------


def _assert_rows_are_simulate(spec, table, rows):
    protocol = spec.protocol
    for i in rows:
        row = {n: table[n][i] for n in table.names}
        draw = spec.draw(int(row["run"]))
        controller = make_controller(str(row["controller"]), draw.case(), protocol)
        m = run_metrics(simulate(controller, draw.scenario(protocol)))
        where = f"run {row['run']} {row['controller']}"
        assert row["status"] == m.status, where
        assert row["fell"] == m.fell and row["saturated"] == m.saturated, where
        # Same trajectory bit for bit: the peak and the duration are exact.
        assert row["peak_tilt_rad"] == m.peak_tilt and row["duration_s"] == m.duration, where
        # Sums run in another order than numpy's pairwise ones: equal to round-off.
        close = {
            "rms_tilt_rad": m.rms_tilt, "rms_yaw_rad": m.rms_yaw, "rms_torque_Nm": m.rms_torque,
            "saturation_frac": m.saturation, "final_speed_mps": m.final_speed,
            "distance_m": m.distance,
        }  # fmt: skip
        for col, value in close.items():
            assert row[col] == pytest.approx(value, rel=1e-12, abs=1e-15), (where, col)
        assert row["slope_deg"] == pytest.approx(math.degrees(draw.scenario().slope), rel=1e-15)


def test_batch_path_equals_simulate_and_run_metrics():
    spec = mc.MonteCarloSpec(n=24, controllers=("lqr-paper", "lqr", "dsc", "dscndo"), perturb=0.3,
                        slope_range=6.0, seed=11)  # fmt: skip
    table = mc.MonteCarloTable(chunk.run_chunk(spec, 0, spec.n), spec)
    fell = np.flatnonzero(table["fell"])
    assert fell.size > 0, "the comparison should include runs that fell"
    _assert_rows_are_simulate(spec, table, list(fell[:3]) + [0, 1, 2, 3, 6, 7])


@pytest.mark.parametrize("jitter", [0.0, 3e-4], ids=["grid", "jitter"])
def test_batch_path_runs_the_robot_as_built(jitter):
    # Motors driven through the firmware conversion, IMU + Kalman tilt, motor-side
    # encoders (and sampling jitter): the batch runs each drawn robot exactly as
    # simulate() does, with the run's own IMU noise and jitter.
    base = asbuilt_protocol()
    sensors = replace(base.sensors, sampling_jitter=jitter)
    protocol = base.replace(sensors=sensors, duration=3.0)
    spec = mc.MonteCarloSpec(n=6, controllers=("lqr-paper", "dsc", "dscndo"), perturb=0.3,
                        slope_range=4.0, seed=5, protocol=protocol)  # fmt: skip
    table = mc.MonteCarloTable(chunk.run_chunk(spec, 0, spec.n), spec)
    assert len(set(np.round(table["rms_tilt_rad"], 12))) == len(table)  # all runs differ
    _assert_rows_are_simulate(spec, table, range(len(table)))
    # gains.json: the gains of the torque controllers inside the voltage drive.
    gains = mc.study_gains(spec)
    assert gains == mc.study_gains(mc.MonteCarloSpec(n=1, controllers=spec.controllers))


# --- determinism ------------------------------------------------------------------------


def test_same_seed_same_table_for_any_workers_chunks_executor(reference_table):
    t = reference_table
    assert len(t) == 10 * len(CTRLS)
    assert np.array_equal(t["run"], np.repeat(np.arange(10), len(CTRLS)))
    assert t["controller"].tolist()[:3] == list(CTRLS)
    again = mc.run(SPEC, execution=on(1, chunk_size=10))
    threads = mc.run(SPEC, execution=on(2, chunk_size=3))
    processes = mc.run(SPEC, execution=on(2, executor="processes", chunk_size=4))
    for other in (again, threads, processes):
        assert t.equals(other)
    other_seed = mc.run(replace(SPEC, seed=8), execution=on(1))
    assert not t.equals(other_seed)
    assert not np.array_equal(t["rms_tilt_rad"], other_seed["rms_tilt_rad"])


def test_local_dask_cluster_equals_serial(reference_table):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:  # fmt: skip
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        table = mc.run(SPEC, execution=on(scheduler=cluster.scheduler_address, chunk_size=3))
    assert table.equals(reference_table)


# --- files, interruption and resume ------------------------------------------------------


def test_resume_after_interrupt_equals_uninterrupted(tmp_path, reference_table):
    full = mc.run(SPEC, execution=on(1, chunk_size=4), out=tmp_path / "full")
    assert full.equals(reference_table)

    out = tmp_path / "cut"

    def interrupt_after_first_chunk(done, total, message):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        mc.run(SPEC, execution=on(1, chunk_size=4), out=out,
               progress=interrupt_after_first_chunk)  # fmt: skip
    chunks = sorted((out / "chunks").iterdir())
    assert [p.name.rsplit("-", 1)[0] for p in chunks] == ["runs-0000000-0000004"]
    digest = SPEC.digest()
    assert chunks[0].name == f"runs-0000000-0000004-{digest}{chunks[0].suffix}"
    assert not list(out.glob("runs.*"))
    assert "study of 10 runs" in (out / "INCOMPLETE").read_text()
    stamp = chunks[0].stat().st_mtime_ns

    calls = []
    resumed = mc.run(SPEC, execution=on(2, chunk_size=2), out=out, resume=True,
                     progress=lambda d, n, m: calls.append(d))  # fmt: skip
    assert resumed.equals(reference_table)
    assert calls[0] == 4  # the finished runs, reported before any new work
    assert chunks[0].stat().st_mtime_ns == stamp  # not recomputed or rewritten
    names = sorted(p.name.rsplit("-", 1)[0] for p in (out / "chunks").iterdir())
    assert names == ["runs-0000000-0000004", "runs-0000004-0000006", "runs-0000006-0000008",
                     "runs-0000008-0000010"]  # fmt: skip
    assert mc.read_table(out).equals(reference_table)
    assert not (out / "INCOMPLETE").exists()

    # A resumed study must be the same study; and a study folder is not overwritten.
    with pytest.raises(ValueError, match=r"perturb \(--perturb\): on disk 0\.2, given 0\.3"):
        mc.run(replace(SPEC, perturb=0.3), out=out, resume=True)
    with pytest.raises(OutputExistsError, match="--resume"):
        mc.run(SPEC, out=out)


def test_csv_fallback_round_trips_exactly(tmp_path, monkeypatch, reference_table):
    monkeypatch.setattr(store, "have_pyarrow", lambda: False)
    table = mc.run(SPEC, execution=on(2, chunk_size=5), out=tmp_path, figure=False)
    assert (tmp_path / "runs.csv").is_file() and not (tmp_path / "runs.parquet").exists()
    assert all(p.suffix == ".csv" for p in (tmp_path / "chunks").iterdir())
    assert table.equals(reference_table)
    assert mc.read_table(tmp_path / "runs.csv").equals(reference_table)
    # Resuming a CSV study works without pyarrow; asking for Parquet is refused.
    with pytest.raises(ValueError, match="pyarrow"):
        mc.run(SPEC, out=tmp_path / "pq", format="parquet")


def test_parquet_round_trips_exactly(tmp_path, reference_table):
    pytest.importorskip("pyarrow")
    path = reference_table.write(tmp_path / "t.parquet")
    assert mc.read_table(path).equals(reference_table)


# --- summary ---------------------------------------------------------------------------


def test_summary_counts_failures_and_takes_percentiles_in_degrees(reference_table):
    t = reference_table
    summaries = {s.controller: s for s in mc.summarize(t)}
    assert list(summaries) == list(CTRLS)
    for name, s in summaries.items():
        rows = t.for_controller(name)
        ok = rows["status"] == "completed"
        assert s.runs == 10 and s.failed == int(np.sum(~ok))
        lo, hi = s.failure_interval
        assert lo <= s.failure_rate <= hi
        tilt = np.degrees(rows["rms_tilt_rad"][ok])
        assert s.stats["rms_tilt_deg"][0] == pytest.approx(np.median(tilt))
        assert s.stats["rms_tilt_deg"][1] == pytest.approx(np.percentile(tilt, 95))
        sat = 100 * rows["saturation_frac"][ok]
        assert s.stats["saturation_pct"][1] == pytest.approx(np.percentile(sat, 95))
    text = mc.summary_markdown(t)
    assert "| DSCNDO | 10 |" in text and "[0.8, 1.2]" in text


# --- bad input: a clear error before any work -------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0}, r"n \(number of runs\) = 0: must be a whole number >= 1"),
        ({"n": -3}, r"= -3"),
        ({"perturb": 1.0}, r"perturb = 1\.0: must lie in \[0, 1\)"),
        ({"perturb": -0.1}, r"perturb = -0\.1: must lie in \[0, 1\)"),
        ({"controllers": "lqr-paper,nope"}, r"unknown controller 'nope'; choose from: lqr-paper"),
        ({"controllers": ""}, r"give at least one"),
        ({"slope_range": -2.0}, r"slope_range = -2\.0"),
        ({"workers": 0}, r"workers = 0"),
        ({"scheduler": "tcp://127.0.0.1:1"}, r"scheduler 'tcp://127\.0\.0\.1:1'"),
    ],
)
def test_bad_input_fails_before_any_work(tmp_path, monkeypatch, kwargs, match):
    if "scheduler" in kwargs:
        pytest.importorskip("distributed")

    def no_work(*args):  # pragma: no cover - reached only if validation is missing
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr(execute, "run_chunk", no_work)
    runtime = {k: kwargs.pop(k) for k in ("workers", "scheduler") if k in kwargs}
    study = {"n": 4, "controllers": CTRLS} | kwargs
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=match):
        mc.run(mc.MonteCarloSpec(**study), execution=on(**runtime), out=tmp_path / "study")
    assert time.perf_counter() - t0 < 5.0
    assert not (tmp_path / "study").exists()


# --- command line ------------------------------------------------------------------------


def _mwip() -> list[str]:
    script = Path(sys.executable).with_name("mwip")
    return [str(script)] if script.exists() else [sys.executable, "-m", "mwip"]


def test_cli_writes_table_summary_and_figure(tmp_path):
    out = tmp_path / "mc"
    env = dict(os.environ, MPLBACKEND="Agg")
    cmd = _mwip() + ["montecarlo", "--n", "6", "--controllers", "lqr-paper,dscndo",
                     "--perturb", "0.1", "--slope-range", "2", "--seed", "3", "--workers", "2",
                     "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| DSCNDO | 6 |" in done.stdout and "failure rate" in done.stdout
    table = mc.read_table(out)
    assert len(table) == 12 and table.controllers == ("lqr-paper", "dscndo")
    assert np.all(np.abs(table["slope_deg"]) <= 2.0)
    assert (out / "summary.md").read_text().startswith("# Monte Carlo robustness study")
    assert (out / "distributions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same study again from the CLI: same table (the arguments come from study.json).
    again = subprocess.run(_mwip() + ["montecarlo", "--out", str(out), "--resume"],
                           capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert mc.read_table(out).equals(table)
    spec = mc.MonteCarloSpec(n=6, controllers=("lqr-paper", "dscndo"), perturb=0.1,
                        slope_range=2.0, seed=3)  # fmt: skip
    assert table.equals(mc.run(spec, execution=on(1)))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--n", "0"], "n (number of runs) = 0"),
        (["--n", "5", "--perturb", "1"], "perturb = 1.0"),
        (["--n", "5", "--controllers", "dsc,nope"], "unknown controller 'nope'"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(tmp_path, args, message):
    out = tmp_path / "mc"
    done = subprocess.run(_mwip() + ["montecarlo", *args, "--out", str(out)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.startswith("mwip montecarlo: error: ") and message in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_a_study_whose_table_would_not_fit_is_refused(monkeypatch):
    monkeypatch.setenv("MWIP_MAX_MEMORY", str(2**30))
    with pytest.raises(ValueError, match=r"n = 99999999999999999999999: .* at most n = \d+"):
        mc.run(mc.MonteCarloSpec(n=99999999999999999999999, controllers=("dscndo",)))


@pytest.mark.parametrize(
    ("controllers", "match"),
    [("", "at least one"), (5, "must be a list"), (["dsc", 3], "3 is not a controller"),
     ("dsc,dsc", "only once"), ("nope", "unknown controller 'nope'")],
)  # fmt: skip
def test_bad_controller_lists_are_named(controllers, match):
    with pytest.raises(ValueError, match=match):
        mc.MonteCarloSpec(n=2, controllers=controllers)


@pytest.mark.parametrize(
    ("field", "value"), [("perturb", 1.0), ("perturb", True), ("slope_range", -1.0),
                         ("seed", -1), ("n", 0), ("seed", 1.5)],
)  # fmt: skip
def test_bad_study_arguments_are_named(field, value):
    args = {"n": 2, field: value}
    with pytest.raises(ValueError, match=rf"{field.split()[0]}.* = {value!r}"):
        mc.MonteCarloSpec(**args)


# --- growing, and a study folder that cannot be trusted ---------------------------------


def test_growing_a_study_equals_a_fresh_one(tmp_path, reference_table):
    out = tmp_path / "grow"
    mc.run(replace(SPEC, n=6), execution=on(1, chunk_size=4), out=out, figure=False)
    grown = mc.run(SPEC, execution=on(2, chunk_size=3), out=out, resume=True, figure=False)
    assert grown.equals(reference_table)
    assert mc.read_manifest(out)["n"] == 10
    with pytest.raises(ValueError, match="can grow but not shrink"):
        mc.run(replace(SPEC, n=8), out=out, resume=True)


def test_a_chunk_of_another_study_is_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    mc.run(dsc_study(4, seed=1), execution=on(1, chunk_size=2), out=a, figure=False)
    mc.run(dsc_study(4, seed=2), execution=on(1, chunk_size=2), out=b, figure=False)
    foreign = sorted((b / "chunks").iterdir())[0]
    mine = sorted((a / "chunks").iterdir())[0]
    mine.unlink()
    shutil.copy(foreign, a / "chunks" / foreign.name)
    with pytest.raises(ValueError, match="a chunk of another study"):
        mc.run(dsc_study(4, seed=1), out=a, resume=True)
    # Renamed to look like this study's: its draws give it away.
    (a / "chunks" / foreign.name).rename(mine)
    with pytest.raises(ValueError, match="does not hold runs 0..1 of this study"):
        mc.run(dsc_study(4, seed=1), out=a, resume=True)


@pytest.mark.parametrize(
    ("text", "match"),
    [("[1, 2]", "must be a JSON object"),
     ('{"study": {"controllers": 5, "perturb": 0.2, "slope_range_deg": 0, "seed": 0},'
      ' "n": 4, "format": "csv"}', "'controllers' = 5"),
     ('{"study": {"controllers": "dsc", "perturb": 0.2, "slope_range_deg": 0, "seed": 0},'
      ' "n": 4, "format": "csv"}', "'controllers' = 'dsc'"),
     ('{"study": {"controllers": ["dsc"], "perturb": 0.2, "slope_range_deg": 0, "seed": 0},'
      ' "n": 4, "format": "../../pwned.csv"}', "'format' = '../../pwned.csv'"),
     ("\x00\x01garbage", "not a Monte Carlo study manifest")],
    ids=["list", "controllers-int", "controllers-str", "format-path", "binary"],
)  # fmt: skip
def test_a_bad_manifest_is_named_and_nothing_is_written(tmp_path, text, match):
    out = tmp_path / "s"
    out.mkdir()
    (out / "study.json").write_text(text, encoding="utf-8")
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(ValueError, match=match):
        mc.run(dsc_study(4), out=out, resume=True)
    with pytest.raises(ValueError, match=match):
        mc.read_manifest(out)
    assert sorted(p.name for p in out.iterdir() if p.name != ".lock") == before
    assert not (tmp_path / "pwned.csv").exists()


def test_links_planted_in_the_study_folder_are_not_followed(tmp_path):
    out = tmp_path / "s"
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me", encoding="utf-8")
    mc.run(dsc_study(4, seed=1), execution=on(1, chunk_size=2), out=out, figure=False)
    for name in ("summary.md", "runs.parquet", "runs.csv"):
        target = out / name
        if target.exists():
            target.unlink()
            target.symlink_to(victim)
    mc.run(dsc_study(4, seed=1), out=out, resume=True, figure=False)
    assert victim.read_text(encoding="utf-8") == "keep me"
    assert not (out / "summary.md").is_symlink()
    # A chunks folder that is a link is refused.
    other = tmp_path / "other"
    mc.run(dsc_study(2, seed=1), execution=on(1), out=other, figure=False)
    shutil.rmtree(other / "chunks")
    (other / "chunks").symlink_to(tmp_path)
    with pytest.raises(ValueError, match="is a symbolic link"):
        mc.run(dsc_study(2, seed=1), out=other, resume=True)


def test_a_second_study_on_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "s"
    seen = []

    def second(done, total, message):
        if not seen:
            with pytest.raises(ValueError, match="in use by another Monte Carlo study"):
                mc.run(dsc_study(4, seed=1), out=out, resume=True)
            seen.append(done)

    mc.run(dsc_study(4, seed=1), execution=on(1, chunk_size=2), out=out, progress=second)
    assert seen == [2]
    mc.run(dsc_study(4, seed=1), out=out, resume=True)  # the lock is released at the end


def test_a_server_that_is_not_a_dask_scheduler_is_reported_in_time():
    import http.server
    import threading
    import time

    class Silent(http.server.BaseHTTPRequestHandler):
        def handle(self):  # accept the connection and say nothing, like a stuck server
            time.sleep(10)

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Silent)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        address = f"tcp://127.0.0.1:{server.server_address[1]}"
        t0 = time.monotonic()
        with pytest.raises(SchedulerError, match="no Dask scheduler answered within 1 s"):
            mc.run(dsc_study(2), execution=on(scheduler=address, scheduler_timeout=1.0))
        assert time.monotonic() - t0 < 8.0
    finally:
        server.shutdown()


@pytest.mark.parametrize("address", ["inproc://x", "ws://127.0.0.1:1", "tcp://nohost", ""])
def test_unsupported_scheduler_addresses_are_named(address):
    with pytest.raises(SchedulerError, match="scheduler"):
        mc.run(dsc_study(2), execution=on(scheduler=address))


def test_losing_every_dask_worker_stops_the_study_with_its_runs_saved(tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "s"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:  # fmt: skip

        def kill_workers(done, total, message):
            cluster.scale(0)

        with pytest.raises(SchedulerError, match="no workers for 2 s"):
            execution = on(scheduler=cluster.scheduler_address, chunk_size=2,
                           lost_worker_timeout=2.0)  # fmt: skip
            mc.run(dsc_study(40, seed=1), execution=execution, out=out, progress=kill_workers)
    saved = mc.saved_run_count(out)
    assert 2 <= saved < 40


# --- the ranges of the draw ------------------------------------------------------------

DATA = Path(__file__).parent.parent / "data"


def test_default_draws_equal_those_of_fixed_ranges():
    """The draws before the ranges were arguments, stored (tests/data/...reference.csv).

    Written by main at 3a59ca8 with draw_run(i, seed=3, perturb=0.2, slope_range=4.0),
    runs 0-11: noise seed, payload, slope, every factor and plant parameter (repr floats).
    """
    lines = (DATA / "montecarlo_draws_reference.csv").read_text().splitlines()
    head = lines[0].split(",")
    for line in lines[1:]:
        row = dict(zip(head, line.split(","), strict=True))
        d = mc.draw_run(int(row["run"]), seed=3, perturb=0.2, slope_range=4.0)
        assert d.noise_seed == int(row["noise_seed"])
        got = {
            "payload_mass_kg": d.payload_mass,
            "payload_height_m": d.payload_height,
            "slope_deg": d.slope_deg,
        } | {f"f_{n}": d.factors[n] for n in mc.PERTURBED}
        got |= {f"plant_{n}": getattr(d.plant, n) for n in mc.PERTURBED}
        assert {k: v.hex() for k, v in got.items()} == {
            k: float(row[k]).hex() for k in got
        }  # fmt: skip


def test_explicit_default_ranges_are_the_same_study_bit_for_bit(tmp_path):
    implicit = dsc_study(3, seed=2)
    explicit = mc.MonteCarloSpec(n=3, controllers=("dsc",), seed=2, perturb=0.2,
                                 slope_range=0.0, payload_mass=[0.0, 0.8],
                                 payload_height=(0.1, 0.2))  # fmt: skip
    assert explicit.identity() == implicit.identity()
    assert explicit.digest() == implicit.digest()  # old folders' chunk names still match
    assert mc.run(explicit, execution=on(1)).equals(mc.run(implicit, execution=on(1)))
    mc.run(explicit, execution=on(1), out=tmp_path / "s", figure=False)
    stored = mc.read_manifest(tmp_path / "s")
    assert stored["payload_mass_kg"] == [0.0, 0.8] and stored["payload_height_m"] == [0.1, 0.2]


def test_a_payload_range_moves_the_payload_alone():
    base = mc.MonteCarloSpec(n=4, controllers=("dsc",), seed=5, slope_range=3.0)
    fixed = replace(base, payload_mass=(0.3, 0.3), payload_height=(0.15, 0.25))
    for i in range(4):
        a, b = base.draw(i), fixed.draw(i)
        assert b.payload_mass == 0.3 and 0.15 <= b.payload_height <= 0.25
        # The same uniform numbers, landing in another range: noise, slope, factors kept.
        assert (b.noise_seed, b.slope_deg, b.factors) == (a.noise_seed, a.slope_deg, a.factors)
        assert b.payload_height - 0.15 == pytest.approx(a.payload_height - 0.10)
    assert fixed.identity()["payload_mass_kg"] == [0.3, 0.3]
    assert fixed.digest() != base.digest()
    none = replace(base, payload_mass=(0.0, 0.0)).draw(1)
    assert none.plant.mb == pytest.approx(CHASSIS.mass * none.factors["mb"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"payload_mass": (0.5, 0.1)}, r"payload_mass = \(0\.5, 0\.1\): must be \[LO, HI\] "
                                       r"with 0 <= LO <= HI <= 1000 kg"),
        ({"payload_mass": (-0.1, 0.1)}, r"payload_mass = \(-0\.1, 0\.1\)"),
        ({"payload_mass": 0.5}, r"payload_mass = 0\.5: must be two numbers"),
        ({"payload_height": (0.1, float("nan"))}, r"payload_height = .*two finite numbers"),
        ({"payload_height": (0.1, 11.0)}, r"HI <= 10 m"),
    ],
)  # fmt: skip
def test_bad_draw_ranges_are_named_with_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mc.MonteCarloSpec(n=2, **kwargs)


def test_ranges_that_can_draw_an_implausible_robot_are_refused_before_any_run():
    from mwip.sim.protocol import protocol_from_dict

    heavy = protocol_from_dict({"robot": {"mb": 8000.0}})
    mc.MonteCarloSpec(n=2, protocol=heavy, payload_mass=(0.0, 200.0))  # 9800 kg at most
    with pytest.raises(
        ValueError,
        match=r"perturb = 0\.2, payload_mass = \[0\.0, 1000\.0\] kg"
        r".*can be implausible \(RobotParams\.mb = 10600\.0",
    ):
        mc.MonteCarloSpec(n=2, protocol=heavy, payload_mass=(0.0, 1000.0))


def test_a_scenario_files_montecarlo_table_sets_the_ranges(tmp_path):
    from mwip.sim.protocol import load_protocol
    from mwip.studies.montecarlo.draws import ranges_from_scenario

    path = tmp_path / "s.toml"
    path.write_text("[montecarlo]\nperturb = 0.1\npayload_mass_kg = [0.2, 0.4]\n")
    assert ranges_from_scenario(path) == {"perturb": 0.1, "payload_mass": (0.2, 0.4)}
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    assert load_protocol(path) == load_protocol(empty)  # the table is the study's alone
    path.write_text("[montecarlo]\npayload_height_m = [0.3, 0.1]\n")
    with pytest.raises(ValueError, match=r"s\.toml \[montecarlo\] payload_height_m = \[0\.3, "):
        ranges_from_scenario(path)
    path.write_text("[montecarlo]\npayload_kg = [0.3, 0.1]\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) 'payload_kg'; allowed: perturb"):
        ranges_from_scenario(path)
    path.write_text("montecarlo = 3\n")
    with pytest.raises(ValueError, match=r"\[montecarlo\] must be a table"):
        load_protocol(path)


def test_a_study_json_written_before_the_payload_ranges_resumes(tmp_path):
    import json

    out = tmp_path / "s"
    mc.run(dsc_study(2, seed=1), execution=on(1), out=out, figure=False)
    manifest = json.loads((out / "study.json").read_text())
    for key in ("payload_mass_kg", "payload_height_m"):
        del manifest["study"][key]
    (out / "study.json").write_text(json.dumps(manifest))
    grown = mc.run(dsc_study(3, seed=1), execution=on(1), out=out, resume=True, figure=False)
    assert grown.equals(mc.run(dsc_study(3, seed=1), execution=on(1)))
    with pytest.raises(
        ValueError,
        match=r"payload_mass_kg \(--payload-mass\): on disk "
        r"\[0\.0, 0\.8\], given \[0\.0, 0\.5\]",
    ):
        mc.run(replace(dsc_study(3, seed=1), payload_mass=(0.0, 0.5)), out=out, resume=True)


def test_the_table_of_an_unfinished_folder_is_not_read_as_the_study(tmp_path):
    out = tmp_path / "s"
    mc.run(dsc_study(2), execution=on(1), out=out, figure=False)
    assert not (out / "INCOMPLETE").exists() and len(mc.read_table(out)) == 2
    (out / "INCOMPLETE").write_text("partial\n")
    with pytest.raises(ValueError, match="not finished .*INCOMPLETE.* --resume"):
        mc.read_table(out)
    assert len(mc.read_table(out / "runs.parquet" if (out / "runs.parquet").exists()
                             else out / "runs.csv")) == 2  # fmt: skip

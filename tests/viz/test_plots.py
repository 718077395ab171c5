"""Figures say what they should (read back from the figure objects), and the study's
verdict treats a run that did not complete as a loss."""

import math

import numpy as np
import pytest

import mwip
from mwip.control import DSCNDO, LQR
from mwip.sim.metrics import RunMetrics
from mwip.studies import montecarlo
from mwip.studies.reproduce import StudyRow, StudyTable, claim_holds
from mwip.viz import figures as plots


def _metrics(rms_tilt_deg, rms_yaw_deg, status="completed", duration=10.0):
    return RunMetrics(
        rms_tilt=math.radians(rms_tilt_deg), rms_yaw=math.radians(rms_yaw_deg),
        peak_tilt=math.radians(5.0), rms_torque=0.1, final_speed=0.0, distance=0.0,
        saturation=0.0, fell=status == "fell", status=status, duration=duration,
    )  # fmt: skip


def _table(**runs):
    return StudyTable(tuple(StudyRow("case1", name, m) for name, m in runs.items()))


def test_a_fallen_run_loses_every_comparison():
    # The LQR fell at 1.3 s, before the yaw push: its RMS yaw (0.000) is not a win.
    t = _table(
        **{"lqr-paper": _metrics(16.3, 0.0, "fell", 1.3)},
        dsc=_metrics(0.6, 0.036),
        dscndo=_metrics(0.2, 0.031),
    )
    assert claim_holds(t, "case1") == {
        "rms_tilt dscndo<dsc": True, "rms_tilt dscndo<lqr-paper": True,
        "rms_yaw dscndo<dsc": True, "rms_yaw dscndo<lqr-paper": True,
    }  # fmt: skip
    # DSCNDO falling loses, although its numbers over 0.5 s are the smallest.
    t = _table(
        **{"lqr-paper": _metrics(3.0, 1.0)},
        dsc=_metrics(0.6, 0.036),
        dscndo=_metrics(0.01, 0.0, "fell", 0.5),
    )
    assert not any(claim_holds(t, "case1").values())


def test_a_diverged_run_loses_every_comparison():
    nan = float("nan")
    t = _table(
        **{"lqr-paper": _metrics(nan, nan, "diverged", 2.0)},
        dsc=_metrics(0.6, 0.036),
        dscndo=_metrics(0.2, 0.031),
    )
    assert all(claim_holds(t, "case1").values())
    t = _table(
        **{"lqr-paper": _metrics(3.0, 1.0)},
        dsc=_metrics(0.6, 0.036),
        dscndo=_metrics(nan, nan, "diverged", 2.0),
    )
    assert not any(claim_holds(t, "case1").values())


# --------------------------------------------------------------------------------------
# Figures: capture the Figure instead of writing PNGs, and read it back.


@pytest.fixture
def figures(monkeypatch):
    from matplotlib.figure import Figure

    saved = []

    def savefig(self, path, **kw):
        self.canvas.draw()  # the layout and the tick labels, as in a real save
        saved.append(self)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


def _texts(fig) -> list[str]:
    return [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]


def test_envelope_is_min_max_and_mean_over_windows():
    t = np.arange(10) * 0.5
    v = np.array([1.0, -1.0, 2.0, 0.0, 5.0, 5.0, -3.0, 1.0, 0.0, 9.0])
    tc, lo, hi, mean = plots._envelope(t, v, 4)  # the last, partial window is dropped
    np.testing.assert_allclose(tc, [0.75, 2.75])
    np.testing.assert_array_equal(lo, [-1.0, -3.0])
    np.testing.assert_array_equal(hi, [2.0, 5.0])
    np.testing.assert_allclose(mean, [0.5, 2.0])


@pytest.fixture(scope="module")
def runs():
    case = mwip.CASES["case0"]
    scenario = mwip.paper_protocol().scenario(case).replace(duration=2.0)
    return {
        "lqr-paper": mwip.simulate(LQR.paper(), scenario),
        "dscndo": mwip.simulate(DSCNDO(case.nominal), scenario),
    }


def test_drive_figure_draws_chatter_as_an_envelope_with_both_wheels(runs, figures, tmp_path):
    lqr = runs["lqr-paper"]
    assert np.mean(lqr.at_limit) > plots.CHATTER_FRAC  # the case the envelope is for
    plots.drive_figure(runs, mwip.CASES["case0"], tmp_path / "d.png")
    (fig,) = figures
    texts = _texts(fig)
    pct = 100 * np.mean(lqr.at_limit)
    assert any(f"torque limit in {pct:.1f} % of samples" in s for s in texts)
    n = lqr.torque.shape[0]
    for ax in fig.axes:
        title = ax.get_title(loc="left")
        if not title.startswith("LQR"):
            continue
        labels = [line.get_label() for line in ax.get_lines()]
        assert {"right wheel u_r", "left wheel u_l"} <= set(labels)
        # Window means, not every sample; a band per wheel behind them.
        for line in ax.get_lines():
            if line.get_label().endswith(("u_r", "u_l")):
                assert len(line.get_xdata()) == n // plots._windows(lqr)
        assert len(ax.collections) == 2
        assert ax.get_legend() is None  # the key sits in its own panel, off the traces


def test_case_figure_zooms_on_dsc_family(runs, figures, tmp_path):
    plots.case_figure(runs, mwip.CASES["case0"], tmp_path / "c.png")
    (fig,) = figures
    zoom = [ax for ax in fig.axes if "(zoomed)" in ax.get_title(loc="left")]
    assert len(zoom) == 2
    tilt = zoom[0]
    lo, hi = tilt.get_ylim()
    dsc_tilt = np.degrees(runs["dscndo"].theta)
    lqr_tilt = np.degrees(runs["lqr-paper"].theta)
    assert lo <= dsc_tilt.min() and hi >= dsc_tilt.max()
    assert hi - lo < 0.5 * (lqr_tilt.max() - lqr_tilt.min())
    assert [line.get_label() for line in tilt.get_lines()][0] == "DSCNDO"


def test_table4_figure_marks_the_fallen_run(figures, tmp_path):
    t = _table(
        **{"lqr-paper": _metrics(16.3, 0.0, "fell", 1.3)},
        dsc=_metrics(0.6, 0.036),
        dscndo=_metrics(0.2, 0.031),
    )
    plots.rms_figure(t, tmp_path / "t.png")
    (fig,) = figures
    marks = [s for s in _texts(fig) if "fell at 1.30 s" in s]
    assert len(marks) == 2  # on the tilt and on the yaw bars
    assert any(s.startswith("0,") for s in marks)  # the 0 yaw is shown, and why


def test_plot_result_labels_and_observer_panel(runs, figures, tmp_path):
    plots.plot_result(runs["dscndo"], tmp_path / "a.png")
    plots.plot_result(runs["lqr-paper"], tmp_path / "b.png")
    with_ndo, without = figures
    ylabels = [ax.get_ylabel() for ax in with_ndo.axes if ax.get_ylabel()]
    assert ylabels[:4] == ["tilt theta (deg)", "yaw alpha (deg)", "forward speed (m/s)",
                           "torque (N m)"]  # fmt: skip
    assert "disturbance\nestimate (N m)" in ylabels
    assert not any("estimate" in ax.get_ylabel() for ax in without.axes)
    # The pushes (3.0-3.2 s in the paper protocol) are shaded on every time axis.
    for ax in with_ndo.axes:
        if ax.get_ylabel():
            spans = [p for p in ax.patches if p.get_x() == pytest.approx(3.0)]
            assert spans, ax.get_ylabel()


@pytest.fixture(scope="module")
def mc_table():
    spec = montecarlo.MonteCarloSpec(
        n=24, controllers=("lqr-paper", "dsc", "dscndo"), slope_range=5.0
    )
    return montecarlo.run(spec, execution=montecarlo.Execution(workers=1))


def test_distributions_figure_medians_and_plain_log_ticks(mc_table, figures, tmp_path):
    montecarlo.plot_distributions(mc_table, tmp_path / "m.png")
    (fig,) = figures
    summaries = montecarlo.summarize(mc_table)
    panel = next(ax for ax in fig.axes if ax.get_title() == "RMS tilt (deg)")
    assert panel.get_yscale() == "log"
    labels = [t.get_text() for t in panel.get_yticklabels() + panel.get_yticklabels(minor=True)]
    assert labels and not any("10^" in s or "times" in s for s in labels)
    for s in labels:
        if s:
            float(s)  # plain numbers
    # One black median line per controller, at the summary's median.
    medians = [ln for ln in panel.get_lines() if ln.get_color() == "k" and ln.get_lw() > 1.5]
    got = sorted(float(ln.get_ydata()[0]) for ln in medians)
    want = sorted(s.stats["rms_tilt_deg"][0] for s in summaries)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert not fig.get_layout_engine()  # fixed layout: cheap whatever the number of runs

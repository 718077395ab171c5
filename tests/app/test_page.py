"""The app in a real browser: headless Chromium driving the page, read back from its traces.

Every number asserted is read from the page's own trace data (``window.mwip.trace``: what
the page draws) or from the files it exported.
"""

import csv
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import CHROMIUM_INSTALL
from mwip.sim.loop import simulate
from mwip.sim.protocol import load_protocol, make_controller

pytestmark = [
    pytest.mark.needs_tools("chromium", "chromedriver", install=CHROMIUM_INSTALL),
    pytest.mark.slow,
]


def _window(tr, key, t0, t1):
    t = np.array(tr["t"], dtype=float)
    y = np.array([np.nan if v is None else v for v in tr[key]], dtype=float)
    keep = (t >= t0) & (t < t1)
    return t[keep], y[keep]


def test_the_page_loads_without_console_errors(page):
    page.wait_time(1.0)
    assert page.js("window.mwip.drawn") > 10
    assert page.console_errors() == []
    assert page.js("window.mwip.errors") == []


def test_the_default_robot_balances_for_10_s(page):
    page.driver.find_element("css selector", "#speeds button[data-speed='2']").click()
    page.wait_time(10.0, timeout=60)
    tr = page.trace(0)
    assert tr["running"] is True
    _, theta = _window(tr, "theta", 0.0, 10.0)
    assert theta.size >= 1900  # every sample of 10 s at 5 ms reached the page
    assert abs(theta[0]) == pytest.approx(0.05, abs=0.02)  # the initial tilt
    _, late = _window(tr, "theta", 3.0, 10.0)
    assert np.max(np.abs(late)) < math.radians(0.5)  # upright, within the sensor noise


def test_a_pitch_push_gives_a_visible_transient_and_recovery(page):
    page.wait_time(3.0)
    page.click("push-pitch-plus")  # 0.5 N m for 0.1 s on the tilt row
    t_push = page.event_time("pitch push +0.5 N m")  # when the loop took it
    page.wait_time(t_push + 3.5)
    tr = page.trace(0)
    _, before = _window(tr, "theta", t_push - 1.0, t_push)
    _, during = _window(tr, "theta", t_push, t_push + 1.0)
    _, after = _window(tr, "theta", t_push + 2.5, t_push + 3.5)
    assert np.max(np.abs(before)) < math.radians(0.3)
    assert np.max(np.abs(during)) > math.radians(1.0)  # a transient one sees
    assert np.max(np.abs(after)) < math.radians(0.3)  # and the recovery
    events = page.js(
        "Array.from(document.querySelectorAll('#timeline li')).map(e => e.textContent)"
    )
    assert any("pitch push +0.5 N m" in e for e in events)
    page.screenshot("push.png")


def test_holding_the_up_arrow_drives_a_tracking_controller_forward(page):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    page.select("ctrl1", "lqi")
    page.click("compare")
    page.wait("window.mwip.hello.robots.length === 2")
    page.choose("dscndo-drive")  # side by side: dscndo-drive and lqi
    start = [(page.trace(i)["x"][-1], page.trace(i)["y"][-1]) for i in (0, 1)]
    ActionChains(page.driver).key_down(Keys.ARROW_UP).perform()
    time.sleep(2.5)
    ActionChains(page.driver).key_down(Keys.ARROW_LEFT).perform()
    time.sleep(1.0)
    ActionChains(page.driver).key_up(Keys.ARROW_LEFT).perform()
    time.sleep(1.5)
    ActionChains(page.driver).key_up(Keys.ARROW_UP).perform()
    page.wait(f"window.mwip.trace[0].t.slice(-1)[0] > {page.sim_time() + 1.5}")
    page.screenshot("drive.png")
    for i in (0, 1):
        tr = page.trace(i)
        assert tr["x"][-1] - start[i][0] >= 1.0  # metres forward
        assert tr["y"][-1] - start[i][1] > 0.05  # and to the left: the yaw-rate command
        assert max(tr["v_d"]) == pytest.approx(0.5)  # the command reached the loop
        assert max(tr["omega_d"]) == pytest.approx(1.0)
        assert tr["v_d"][-1] == 0.0  # released: hold position
    assert len(page.js("window.mwip.latency")) >= 4  # each key acknowledged by the loop


def test_a_gain_change_takes_effect_at_once(page):
    page.select("ctrl1", "dscndo")
    page.click("compare")  # robot 2: the same controller, the same run
    page.wait("window.mwip.hello.robots.length === 2 && window.mwip.trace[1].t.length > 200")
    page.type_into("gain-1-k11_per_s", "12")
    t_change = page.event_time("k11_per_s = 12")
    page.click("push-pitch-plus")
    t_push = page.event_time("pitch push")
    page.wait_time(t_push + 1.5)
    a, b = page.trace(0), page.trace(1)
    n = min(len(a["t"]), len(b["t"]))
    t = np.array(a["t"][:n])
    ta, tb = np.array(a["theta"][:n]), np.array(b["theta"][:n])
    same = t < t_change
    assert np.array_equal(ta[same], tb[same])  # one run, bit for bit, until the change
    later = t > t_push
    assert np.max(np.abs(ta[later] - tb[later])) > math.radians(0.1)  # then another
    page.screenshot("side-by-side.png")


def test_the_exported_toml_replays_in_mwip_simulate(page, app_server, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    exports = app_server[1]
    page.select("ctrl0", "dscndo-drive")
    page.wait(
        "window.mwip.hello.robots[0] === 'dscndo-drive' && window.mwip.trace[0].t.length > 100"
    )
    page.js("document.activeElement.blur(), true")
    page.click("push-pitch-minus")
    ActionChains(page.driver).key_down(Keys.ARROW_UP).key_down(Keys.ARROW_LEFT).perform()
    time.sleep(1.5)
    ActionChains(page.driver).key_up(Keys.ARROW_LEFT).perform()
    time.sleep(0.5)
    ActionChains(page.driver).key_up(Keys.ARROW_UP).perform()
    time.sleep(0.5)
    page.click("pause")
    page.wait("window.mwip.hello && document.getElementById('pause').textContent === 'Resume'")
    time.sleep(0.3)
    page.click("export-toml")
    page.click("export-npz")
    page.wait("window.mwip.exported.length >= 2")
    names = page.js("window.mwip.exported")
    toml = exports / next(n for n in names if n.endswith(".toml"))
    npz = np.load(exports / next(n for n in names if n.endswith(".npz")))
    text = toml.read_text()
    assert "[[push]]" in text and "[command]" in text
    final_page = np.array(page.trace(0)["state"], dtype=float)
    np.testing.assert_array_equal(final_page, npz["final_state"])
    # The command line: the same run, to the CSV's nine digits.
    out = tmp_path / "replay.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "mwip", "simulate", "--case", "custom", "--controller",
         "dscndo-drive", "--scenario", str(toml), "--csv", str(out)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.reader(out.open()))
    last = dict(zip(rows[0], map(float, rows[-1]), strict=True))
    assert last["time_s"] == pytest.approx(float(npz["time"][-1]), abs=1e-12)
    for name in ("psi_rad", "theta_rad", "alpha_rad", "x_m", "y_m"):
        assert last[name] == pytest.approx(float(npz[name.rsplit("_", 1)[0]][-1]), rel=1e-8,
                                           abs=1e-12)  # fmt: skip
    # What mwip simulate runs, in full precision: the final state within 1e-9.
    protocol = load_protocol(toml)
    result = simulate(make_controller("dscndo-drive", protocol.robot, protocol),
                      protocol.scenario(protocol.robot))  # fmt: skip
    assert np.max(np.abs(result.state[-1] - npz["final_state"])) <= 1e-9
    assert np.hypot(*npz["final_state"][6:8]) > 0.1  # it drove


def test_a_bad_value_gives_a_message_and_the_run_goes_on(page):
    page.wait_time(1.0)
    page.type_into("num-payload_kg", "99")
    page.wait("document.getElementById('error').textContent.length > 0")
    message = page.js("document.getElementById('error').textContent")
    assert message.startswith("app.payload_kg = 99")
    assert "\n" not in message
    page.wait("document.getElementById('num-payload_kg').value === '0'")  # the value in force
    t = page.sim_time()
    page.wait_time(t + 0.5)  # the server keeps running this page
    page.type_into("gain-0-k11_per_s", "fast")
    page.wait("document.getElementById('error').textContent.includes('fast')")
    page.screenshot("error.png")
    assert page.console_errors() == []

"""Speed of ``mwip app``: the loop's real-time factor, the page's frame rate, key latency.

- Real-time factor (in this process, no browser): simulated seconds per wall second of a
  page's server work, one robot and two side by side (two threads: the compiled loop
  releases the GIL), advanced as the server does, one window per frame at 60 frames/s
  (about 3.3 samples a window), each frame also packed as the page's JSON. Reference in
  the same run: ``mwip.simulate`` of the same run in one call (what the window overhead
  costs against it). Target: >= 1 with two robots on 2 cores.
- Frames drawn per second and latency (headless Chromium, as the tests run it): the page's
  own count of ``requestAnimationFrame`` draws over 10 s with two robots; the time from a
  key event (dispatched in the page) to the acknowledgement that the loop ran a window with
  the new command (a round trip: an upper bound on key-to-loop). Targets: >= 30 frames/s,
  <= 100 ms. Headless Chromium draws without a GPU (software raster), so the frame rate
  is a lower bound on what a desktop browser draws.

Run: ``python benchmarks/bench_app.py`` (needs the extra ``app``, selenium, and
``chromium``/``chromium-driver`` for the browser part, which it skips without them).
About a minute.
"""

from __future__ import annotations

import json
import os
import platform
import queue
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import mwip
from _machine import cpuinfo
from mwip.app.server import FRAME_RATE, frame_message
from mwip.app.session import Session
from mwip.sim.loop import simulate
from mwip.sim.protocol import make_controller

RUN_S = 20.0


def line(text: str = "") -> None:
    print(text, flush=True)


def machine() -> None:
    cpu, _ = cpuinfo()
    line(f"machine: {cpu}; {os.cpu_count()} logical CPUs; python {platform.python_version()}, "
         f"numpy {np.__version__}, mwip {mwip.__version__}")  # fmt: skip
    line(f"load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


def realtime_factor(controllers, pool) -> float:
    session = Session(controllers=controllers)
    session.advance(1, pool)
    Ts = session.protocol.sampling_period
    per_frame = 1.0 / FRAME_RATE
    budget = 0.0
    t0 = time.perf_counter()
    while session.time < RUN_S:
        budget += per_frame
        n = int(budget / Ts + 1e-9)
        budget -= n * Ts
        windows = session.advance(n, pool)
        json.dumps(frame_message(session, windows, {"rtf": None}, len(session.events)))
    return session.time / (time.perf_counter() - t0)


def reference_factor() -> float:
    session = Session(controllers=("dscndo",))
    case, protocol = session.case, session.protocol
    scenario = protocol.scenario(case).replace(duration=RUN_S)
    simulate(make_controller("dscndo", case, protocol), scenario)
    t0 = time.perf_counter()
    simulate(make_controller("dscndo", case, protocol), scenario)
    return RUN_S / (time.perf_counter() - t0)


def browser_part() -> None:
    if shutil.which("chromium") is None or shutil.which("chromedriver") is None:
        line("browser: skipped (apt-get install -y chromium chromium-driver)")
        return
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        line("browser: skipped (pip install selenium)")
        return
    folder = tempfile.mkdtemp(prefix="mwip-bench-app-")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mwip", "app", "--no-browser", "--port", "0", "--export-dir",
         os.path.join(folder, "exports"), "--controller", "dscndo-drive", "--controller", "lqi"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=folder,
    )  # fmt: skip
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    url = None
    while url is None:
        text = lines.get(timeout=600)
        if text.startswith("mwip app at "):
            url = text.split()[3]
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--window-size=1440,1300", f"--user-data-dir={folder}/profile"):  # fmt: skip
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    try:
        driver.get(url)
        end = time.monotonic() + 120
        while not driver.execute_script("return window.mwip && window.mwip.frames > 30"):
            if time.monotonic() > end:
                raise RuntimeError("the page did not start")
            time.sleep(0.2)
        drawn0 = driver.execute_script("return [window.mwip.drawn, performance.now()]")
        fps_samples = []
        for _ in range(10):
            time.sleep(1.0)
            fps_samples.append(driver.execute_script("return window.mwip.fps"))
        drawn1 = driver.execute_script("return [window.mwip.drawn, performance.now()]")
        fps = 1e3 * (drawn1[0] - drawn0[0]) / (drawn1[1] - drawn0[1])
        draw_ms = driver.execute_script("return window.mwip.drawMs")
        line(f"frames drawn: {fps:.1f} /s over 10 s, two robots (page's 1 s counts: "
             f"{min(fps_samples):.0f}-{max(fps_samples):.0f}); target >= 30: "
             f"{'met' if fps >= 30 else 'MISSED'}")  # fmt: skip
        line(f"  one frame takes {draw_ms:.1f} ms of the page's script to draw "
             f"({1e3 / draw_ms:.0f} frames/s if the browser had a core to itself)")  # fmt: skip
        reference = _blank_page_fps(driver)
        line(f"  reference, same browser, same run: a page drawing one empty canvas: "
             f"{reference:.1f} frames/s; the app draws {fps / reference:.2f} of it")  # fmt: skip
        driver.get(url)
        end = time.monotonic() + 120
        while not driver.execute_script("return window.mwip && window.mwip.frames > 30"):
            if time.monotonic() > end:
                raise RuntimeError("the page did not start")
            time.sleep(0.2)
        for i in range(20):
            kind = "keydown" if i % 2 == 0 else "keyup"
            driver.execute_script(
                f"document.dispatchEvent(new KeyboardEvent('{kind}', {{key: 'ArrowUp'}}))"
            )
            time.sleep(0.4)
        lat = driver.execute_script("return window.mwip.latency")
        server = driver.execute_script("return window.mwip.inputMs")
        med, worst = statistics.median(lat), max(lat)
        line(f"key to loop and back: median {med:.0f} ms, max {worst:.0f} ms over {len(lat)} key "
             f"events (one frame is {1e3 / FRAME_RATE:.1f} ms); target <= 100 ms: "
             f"{'met' if med <= 100 else 'MISSED'}")  # fmt: skip
        if server:
            line(f"  of which in the server, from a key's message arriving to the first sample "
                 f"that uses it: median {statistics.median(server):.0f} ms, max "
                 f"{max(server):.0f} ms")  # fmt: skip
    finally:
        driver.quit()
        proc.terminate()
        proc.wait(timeout=10)
        shutil.rmtree(folder, ignore_errors=True)


_BLANK = (
    "data:text/html,<canvas id=c width=900 height=150></canvas><script>"
    "window.n=0;function f(){const g=document.getElementById('c').getContext('2d');"
    "g.clearRect(0,0,900,150);window.n++;requestAnimationFrame(f)}requestAnimationFrame(f)"
    "</script>"
)


def _blank_page_fps(driver) -> float:
    """Frames per second of a page that only clears a canvas: this browser's ceiling here."""
    driver.get(_BLANK)
    time.sleep(1.0)
    n0, t0 = driver.execute_script("return [window.n, performance.now()]")
    time.sleep(5.0)
    n1, t1 = driver.execute_script("return [window.n, performance.now()]")
    return 1e3 * (n1 - n0) / (t1 - t0)


def main() -> None:
    machine()
    ref = reference_factor()
    line(f"reference: mwip.simulate, one call, DSCNDO, {RUN_S:g} s: {ref:,.0f}x real time")
    with ThreadPoolExecutor(max_workers=2) as pool:
        for controllers in (("dscndo",), ("dscndo", "lqr"), ("dscndo-drive", "lqi")):
            rtf = realtime_factor(controllers, pool)
            verdict = "" if len(controllers) == 1 else (
                f"; target >= 1: {'met' if rtf >= 1 else 'MISSED'}")  # fmt: skip
            line(f"real-time factor, {' + '.join(controllers)}: {rtf:,.1f} "
                 f"(windows of {200 / FRAME_RATE:.1f} samples; {rtf / ref:.3f} of one call)"
                 f"{verdict}")  # fmt: skip
    browser_part()
    line(f"load average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

"""The app's server in a subprocess (``mwip app``) and a headless Chromium driving its page.

The browser tests skip, saying what to install, without Chromium and its driver (Debian:
``apt-get install -y chromium chromium-driver``), Selenium or the extra ``app``. No browser
is ever downloaded: Selenium is pointed at /usr/bin/chromium and /usr/bin/chromedriver.

``MWIP_APP_SCREENSHOTS=DIR`` saves the tests' screenshots there (docs/app/ holds them).
"""

import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import pytest

CHROMIUM_INSTALL = "apt-get update && apt-get install -y chromium chromium-driver"
BROWSER = pytest.mark.needs_tools("chromium", "chromedriver", install=CHROMIUM_INSTALL)
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--window-size=1440,1300")  # fmt: skip


@pytest.fixture(scope="package")
def app_server(tmp_path_factory):
    """Run ``mwip app --no-browser --port 0``; yield (url, export folder)."""
    pytest.importorskip("starlette", reason='needs the extra app: pip install -e ".[app]"')
    pytest.importorskip("uvicorn", reason='needs the extra app: pip install -e ".[app]"')
    folder = tmp_path_factory.mktemp("app")
    exports = folder / "exports"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mwip", "app", "--no-browser", "--port", "0", "--export-dir",
         str(exports)],
        cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    url = None
    deadline = time.monotonic() + 600  # a fresh checkout compiles the loop first
    seen = []
    while url is None and time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if line.startswith("mwip app at "):
            url = line.split()[3]
    if url is None:
        proc.kill()
        pytest.fail("mwip app did not start: " + "".join(seen))
    yield url, exports
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def pages(url: str) -> int:
    """How many pages the server runs."""
    with urllib.request.urlopen(url + "pages", timeout=5) as r:
        return json.load(r)["pages"]


class Page:
    """The app's page in a headless Chromium, with what the tests read from it."""

    def __init__(self, driver, url: str):
        self.driver = driver
        self.url = url

    def open(self) -> None:
        self.driver.get(self.url)
        self.wait("window.mwip && window.mwip.ready && window.mwip.frames > 5", 120)

    def js(self, script: str):
        return self.driver.execute_script("return " + script)

    def wait(self, condition: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.js(condition):
                return
            time.sleep(0.05)
        raise AssertionError(f"the page did not reach {condition!r} in {timeout} s")

    def sim_time(self) -> float:
        return float(self.js("window.mwip.trace[0].t.slice(-1)[0] || 0"))

    def wait_time(self, t: float, timeout: float = 60.0) -> None:
        self.wait(f"(window.mwip.trace[0].t.slice(-1)[0] || 0) >= {t}", timeout)

    def trace(self, i: int = 0) -> dict:
        return self.js(f"window.mwip.trace[{i}]")

    def click(self, element_id: str) -> None:
        self.driver.find_element("id", element_id).click()

    def select(self, element_id: str, value: str) -> None:
        from selenium.webdriver.support.ui import Select

        Select(self.driver.find_element("id", element_id)).select_by_value(value)

    def type_into(self, element_id: str, text: str) -> None:
        from selenium.webdriver.common.keys import Keys

        box = self.driver.find_element("id", element_id)
        box.send_keys(Keys.CONTROL + "a" + Keys.NULL + text + Keys.TAB)  # typed over the value

    def timeline(self) -> list[str]:
        return self.js(
            "Array.from(document.querySelectorAll('#timeline li')).map(e => e.textContent)"
        )

    def event_time(self, text: str, timeout: float = 60.0) -> float:
        """Wait for the timeline's event holding ``text``; return its time (s)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in self.timeline():
                if text in line:
                    return float(line.split(" s:")[0])
            time.sleep(0.1)
        raise AssertionError(f"no event {text!r} on the timeline: {self.timeline()}")

    def choose(self, name: str) -> None:
        """Make robot 1's controller ``name`` (a new run) and give the keys to the page."""
        self.select("ctrl0", name)
        self.wait(
            f"window.mwip.hello.robots[0] === '{name}' && window.mwip.trace[0].t.length > 100"
        )
        self.js("document.activeElement.blur(), true")

    def console_errors(self) -> list:
        return [e for e in self.driver.get_log("browser") if e["level"] == "SEVERE"]

    def screenshot(self, name: str) -> None:
        folder = os.environ.get("MWIP_APP_SCREENSHOTS")
        if folder:
            Path(folder).mkdir(parents=True, exist_ok=True)
            self.driver.save_screenshot(str(Path(folder) / name))


@pytest.fixture(scope="package")
def browser():
    """A headless Chromium (fresh profile) under Selenium."""
    if shutil.which("chromium") is None or shutil.which("chromedriver") is None:
        pytest.skip(f"needs chromium and chromedriver on PATH: {CHROMIUM_INSTALL}")
    webdriver = pytest.importorskip("selenium.webdriver",
                                    reason="needs selenium: pip install selenium")  # fmt: skip
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="mwip-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(app_server, browser):
    """The app's page, freshly loaded (a new run); left for a blank page afterwards.

    A page left open keeps drawing and its run keeps the server simulating, so each test
    leaves it, and the browser and server last for this folder's tests only (``package``
    scope), not for the rest of the suite.
    """
    url = app_server[0]
    before = pages(url)
    p = Page(browser, url)
    p.open()
    yield p
    browser.get("about:blank")
    end = time.monotonic() + 30
    while pages(url) > before and time.monotonic() < end:  # the server ends the page's run
        time.sleep(0.05)

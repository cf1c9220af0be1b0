"""The live dashboard, in a real headless Chromium (Debian's chromium + chromium-driver)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import urllib.request

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import online
from feedbackopt.errors import InvalidArgumentError
from feedbackopt.examples import haberle2021 as ex

pytest.importorskip("pyarrow")
from feedbackopt.online.dashboard import Dashboard  # noqa: E402

U0 = np.array([0.9, -0.9])
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def _browser_or_skip():
    required = os.environ.get("FEEDBACKOPT_REQUIRE_CHROMIUM") == "1"
    missing = []
    if CHROMIUM is None or CHROMEDRIVER is None:
        missing.append("Debian's chromium and chromium-driver are not installed "
                       "(apt-get install -y chromium chromium-driver)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("selenium is not installed (pip install 'feedbackopt[online]')")
    if missing:
        if required:
            pytest.fail("; ".join(missing) + " but FEEDBACKOPT_REQUIRE_CHROMIUM=1 (CI)")
        pytest.skip("; ".join(missing))


@pytest.fixture
def browser():
    _browser_or_skip()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="fo-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={profile}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


class Faulty:
    """PlantIO with one late measurement (tick 3) and a sink that clips u to [-0.6, 0.6]."""

    def __init__(self, plant, clock):
        self.io, self.clock, self.reads = online.PlantIO(plant), clock, 0
        self.jacobian = plant.jacobian

    def read(self):
        self.reads += 1
        if self.reads == 4:
            self.clock.advance(2.0)
        return self.io.read()

    def write(self, u):
        return self.io.write(np.clip(u, -0.6, 0.6))


def _text(driver, element_id):
    """The element's text, read in one call (the page redraws between polls)."""
    text = driver.execute_script(
        "const e = document.getElementById(arguments[0]); return e ? e.textContent : null;",
        element_id)
    assert text is not None, f"no element #{element_id} on the page"
    return text.strip()


def _wait_text(driver, element_id, want, timeout=20.0):
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout).until(lambda d: _text(d, element_id) == want,
                                         message=f"#{element_id} never showed {want!r}")


@pytest.mark.slow  # a real browser or a child process: seconds on a busy machine
def test_dashboard_shows_the_run_and_updates_live(browser, tmp_path):
    example = ex.make()
    log = tmp_path / "log"
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock)
    online.Runner(fo.ProjectedGradient(example.problem, 0.1), dev, dev, period=1.0, u0=U0, clock=clock,
                  log=log, read_timeout=0.5).run(10)
    df = online.read_log(log)
    ticks = df[df["event"] != "end"]
    with Dashboard(log) as board:
        assert board.url.startswith("http://127.0.0.1:")
        browser.get(board.url + "?interval=200")
        _wait_text(browser, "ticks", str(len(ticks)))
        assert _text(browser, "status") == "max_steps"
        assert _text(browser, "controller") == "projected-gradient"
        assert _text(browser, "fault-late") == "1"
        assert _text(browser, "fault-clipped") == str(int(df["fault:clipped"].sum()))
        assert int(_text(browser, "fault-clipped")) >= 1
        assert _text(browser, "steps") == str(int((ticks["event"] == "step").sum()))
        y_last = ticks["y:y[0]"].iloc[-1]
        assert float(_text(browser, "latest-y-0")) == pytest.approx(y_last, rel=1e-5)
        u_last = ticks["u:u[1]"].iloc[-1]
        assert float(_text(browser, "latest-u-1")) == pytest.approx(u_last, rel=1e-5)
        # three charts drawn: outputs with their limit lines, set-points, residual and alpha
        paths = browser.find_elements("css selector", "#chart-outputs path")
        limits = browser.find_elements("css selector", "#chart-outputs line.limit")
        assert len(paths) == 1 and len(limits) == 2
        assert len(browser.find_elements("css selector", "#chart-inputs path")) == 2
        assert len(browser.find_elements("css selector", "#chart-residual path")) == 2
        # every asset came from the dashboard itself (no CDN)
        names = browser.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)")
        assert names and all(n.startswith(board.url) for n in names)

        # new steps arrive (the run resumed into the same log): the page follows
        dev2 = Faulty(example.plant, clock)
        dev2.reads = 100  # no more late reads
        online.resume(log, fo.ProjectedGradient(example.problem, 0.1), dev2, dev2, clock=clock).run(7)
        df2 = online.read_log(log)
        ticks2 = df2[df2["event"] != "end"]
        assert len(ticks2) == len(ticks) + 8
        _wait_text(browser, "ticks", str(len(ticks2)))
        assert _text(browser, "status") == "max_steps"
        y_new = ticks2["y:y[0]"].iloc[-1]
        assert y_new != y_last
        from selenium.webdriver.support.ui import WebDriverWait

        WebDriverWait(browser, 20).until(
            lambda d: abs(float(_text(d, "latest-y-0")) - y_new) <= 1e-5 * abs(y_new))


def test_dashboard_api_and_refusals(tmp_path):
    with Dashboard(tmp_path / "not-yet") as board:
        payload = json.loads(urllib.request.urlopen(board.url + "api/log").read())
        assert payload["status"] == "waiting" and payload["n_rows"] == 0
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(board.url + "nothing-here")
    with pytest.raises(InvalidArgumentError, match="loopback"):
        Dashboard(tmp_path, host="0.0.0.0")
    with pytest.raises(InvalidArgumentError, match="port"):
        Dashboard(tmp_path, port=-1)


@pytest.mark.slow  # a real browser or a child process: seconds on a busy machine
def test_dashboard_follows_a_run_in_real_time(browser, tmp_path):
    import threading

    from selenium.webdriver.support.ui import WebDriverWait

    example = ex.make()
    log = tmp_path / "log"
    io = online.PlantIO(example.plant)
    runner = online.Runner(fo.ProjectedGradient(example.problem, 0.1), io, io, period=0.04, u0=U0,
                           log=log)
    out = {}
    thread = threading.Thread(target=lambda: out.setdefault("res", runner.run(100)))
    with Dashboard(log) as board:
        thread.start()
        browser.get(board.url + "?interval=150")
        WebDriverWait(browser, 20).until(lambda d: int(_text(d, "ticks") or 0) >= 5)
        seen_running = _text(browser, "status") == "running"
        first = int(_text(browser, "ticks"))
        thread.join(timeout=60)
        res = out["res"]
        _wait_text(browser, "ticks", str(res.n_ticks))
        _wait_text(browser, "status", "max_steps")
    assert seen_running and first < res.n_ticks == 101

"""The live view in a real browser: Debian's Chromium, headless, driven by Selenium
through Debian's chromium-driver (the driver of the same build; nothing is downloaded
at run time). ``make test`` installs both when run as root; elsewhere these tests skip
and say what is missing.

One lottery drum run, held paused at its start, is watched and steered from the page:
the canvas shows the balls, Resume lets the steps go on and Pause stops them, the drum's
spin typed into the page reaches the wall's angular velocity, and closing the page in
the middle of the run lets the run finish.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import hidem.view as hv
from hidem import scenes

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def _missing() -> str:
    if hv.available() is not None:
        return hv.available()
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install selenium; make test installs it)"
    if not CHROMIUM or not DRIVER:
        return ("Chromium and its driver are not installed (Debian: apt-get install "
                "chromium chromium-driver; make test does this when run as root)")
    return ""


pytestmark = pytest.mark.skipif(bool(_missing()), reason=_missing() or "ok")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    os.environ.setdefault("SE_OFFLINE", "true")    # Selenium Manager: never download
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    # software WebGL (SwiftShader) in a headless browser without a GPU
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
              "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
              "--window-size=1000,750"):
        opts.add_argument(a)
    d = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield d
    try:
        d.quit()
    except Exception:
        pass


def _wait(cond, timeout=30.0, what="condition"):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _button(d, label):
    """The button labelled ``label``, once the page shows it (the Pause/Resume label
    follows the run's state with the next frame)."""
    from selenium.webdriver.common.by import By
    xp = f"//button[normalize-space(.)='{label}']"
    return _wait(lambda: (d.find_elements(By.XPATH, xp) or [None])[0],
                 what=f"a button {label!r} on the page")


def _coloured_pixels(png: bytes, box) -> int:
    """Pixels in box (x0, y0, x1, y1, fractions of the image) that are clearly coloured
    (channel spread > 40 of 255): the viridis balls, not the white background or the
    grey walls."""
    import matplotlib.image as mpimg
    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box
    sub = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]
    spread = sub.max(axis=2) - sub.min(axis=2)
    return int((spread > 40 / 255).sum())


def test_watch_and_steer_the_drum_in_the_browser(browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    sim = scenes.lottery_drum(n_balls=400, omega=3.0)
    sim.skin = sim.scene_info["ball_radius"]
    view = hv.serve(sim, every=20, port=free_port(), verbose=False, out=tmp_path)
    steps = []
    closed = {}

    def record(s):
        steps.append(s.step)
        # the run's own end, 2000 steps after the page was closed (a run long enough
        # for the page's part whatever the machine's speed)
        if "at" in closed and s.step >= closed["at"] + 2000:
            s.stop()
    sim.attach(record, every=10)
    view.request("pause")                      # held at the first chunk until Resume
    total = 10**8
    result = {}

    def run():
        try:
            result["res"] = sim.run(steps=total, progress=False)
        except BaseException as e:             # reported by the test below
            result["error"] = e

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        d = browser
        d.get(view.url)
        status = lambda: d.find_element(By.TAG_NAME, "body").text  # noqa: E731
        _wait(lambda: "PAUSED" in status(), what="the page to show the paused run")
        time.sleep(2.0)                        # the point clouds drawn (software GL)
        # 1. the canvas shows the balls: coloured pixels in the middle of the scene,
        # where the camera looks (left of the control panel, below the notification)
        png = d.get_screenshot_as_png()
        if os.environ.get("HIDEM_VIEW_SCREENSHOT"):
            Path(os.environ["HIDEM_VIEW_SCREENSHOT"]).write_bytes(png)
        # 400 balls of 1 cm seen from ~1 m fill thousands of pixels; a blank scene none
        assert _coloured_pixels(png, (0.2, 0.25, 0.62, 0.95)) > 1000
        # 2. Resume: the steps go on; Pause: they stop
        held = steps[-1] if steps else 0
        _button(d, "Resume").click()
        _wait(lambda: steps and steps[-1] > held + 100, what="steps after Resume")
        for attempt in range(3):
            # on a loaded machine the page re-renders the button as its label changes
            # (Resume -> Pause) and can lose a click made meanwhile: the Python side
            # says whether it came, and only then is the page's PAUSED awaited
            _button(d, "Pause").click()
            try:
                _wait(lambda: view.paused, timeout=10, what="the pause to reach the run")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        _wait(lambda: "PAUSED" in status(),
              what=f"PAUSED on the page after Pause (view.stats {view.stats})")
        s1 = steps[-1]
        time.sleep(1.0)
        assert steps[-1] == s1, "steps were taken while paused"
        # 3. the drum's spin from the page (applied while paused: the run's thread is
        # waiting in the view's observer, so reading the wall here is safe)
        label = d.find_element(By.XPATH, "//label[contains(., 'drum spin')]")
        box = d.find_element(By.ID, label.get_attribute("for"))
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys("6.5", Keys.ENTER)
        _wait(lambda: np.allclose(sim.wall_state(0)["angular_velocity"], (6.5, 0, 0)),
              what="the drum's angular velocity to become 6.5 rad/s")
        assert all(np.allclose(sim.wall_state(i)["angular_velocity"], (6.5, 0, 0))
                   for i in sim.scene_info["drum_walls"])
        # 4. close the page in the middle of the run: the run finishes
        _button(d, "Resume").click()
        _wait(lambda: steps[-1] > s1 + 50, what="steps after the second Resume")
        d.quit()
        closed["at"] = steps[-1]
        th.join(timeout=300)
        assert not th.is_alive(), "the run did not finish after the page was closed"
        assert "error" not in result, result.get("error")
        # it went on for its 2000 steps after the page was gone, and returned
        assert sim.step >= closed["at"] + 2000 and result["res"]["steps"] == sim.step
    finally:
        if th.is_alive():
            view.request("stop")
            th.join(timeout=60)
        view.close()
        sim.close()

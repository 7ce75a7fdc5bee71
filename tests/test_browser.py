"""The Meshcat pages in a real browser: headless Chromium loads the live server's page and the
offline recording, and the page's own scene tree must hold the hand, the true object, the
estimated object, its uncertainty and the contact markers. Screenshots go to
``out/screenshots/`` (and the test's tmp dir)."""

import copy
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from browser import Browser, chromium_or_skip

from drake_inhand.sim.scenario import load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.visualize import start_meshcat

SCREENSHOTS = Path(__file__).resolve().parents[1] / "out" / "screenshots"
LAYERS = ["drake/scene/hand", "drake/scene/object", "drake/estimate/object",
          "drake/estimate/uncertainty", "drake/estimate/contacts"]
VISIBLE_CONTACTS_JS = """
(() => {
  const node = viewer.scene_tree.children.drake.children.estimate.children.contacts;
  return JSON.stringify(Object.keys(node.children).filter(k => node.children[k].object.visible));
})()
"""


def fingertip_grasp(html=None):
    """A fingertip grasp until its four contacts are on, shown in a new Meshcat."""
    chromium_or_skip()
    name, scenario = load_scenario("fingertip_grasp")
    meshcat = start_meshcat()
    result = run_simulation(name, copy.deepcopy(scenario), seed=0, duration=1.2,
                            meshcat=meshcat, html=html, progress=False)
    return meshcat, result


@pytest.fixture(scope="module")
def live():
    """Shown live only: the page shows the run's last state."""
    return fingertip_grasp()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Recorded: the page (and the live one) replays the animation from its start."""
    html = tmp_path_factory.mktemp("browser") / "fingertip.html"
    meshcat, result = fingertip_grasp(html)
    return meshcat, result, html


def save_screenshot(browser, tmp_path, name):
    path = browser.screenshot(tmp_path / name)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(path, SCREENSHOTS / name)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, "a blank screenshot"
    print(f"screenshot: {SCREENSHOTS / name}")
    return path


def check_scene(browser):
    browser.wait_for("typeof viewer !== 'undefined'", 120)
    # The live server streams the scene after the page connects: wait for all of it.
    deadline = time.monotonic() + 60
    while not all((scene := browser.scene(LAYERS))["has"]) and time.monotonic() < deadline:
        time.sleep(0.25)
    assert scene["has"] == [True] * len(LAYERS), dict(zip(LAYERS, scene["has"], strict=True))
    # A marker layer per link (hidden while it has no contact).
    assert "link_3.0_tip" in scene["contacts"] and "link_15.0_tip" in scene["contacts"]
    return scene


def test_live_page_shows_hand_truth_estimate_and_contacts(live, tmp_path):
    meshcat, result = live
    assert meshcat.web_url().startswith("http://127.0.0.1:")
    browser = Browser()
    try:
        browser.open(meshcat.web_url())
        check_scene(browser)
        # The live page shows the run's last state: the estimator's contacts are drawn.
        visible = json.loads(browser.wait_for(VISIBLE_CONTACTS_JS + " || ''", 30))
        estimated = [name for name, on in zip(result.log.contact_link_names,
                                              result.estimate.in_contact[-1], strict=True) if on]
        assert sorted(visible) == sorted(estimated) and len(visible) >= 4
        time.sleep(1.0)  # let the renderer draw a frame
        save_screenshot(browser, tmp_path, "fingertip_live.png")
    finally:
        browser.close()


def test_recording_plays_offline_with_every_layer(recorded, tmp_path):
    _, result, html = recorded
    browser = Browser()
    try:
        browser.open(html.resolve().as_uri())
        check_scene(browser)
        # The recording carries the animation: its clips run to the end of the run, where
        # (played once, clamped) it shows the estimator's final contacts.
        duration = browser.wait_for("viewer.animator && viewer.animator.duration", 30)
        assert duration == pytest.approx(result.duration_s, abs=0.1)
        time.sleep(duration + 1.0)
        visible = json.loads(browser.evaluate(VISIBLE_CONTACTS_JS))
        estimated = [name for name, on in zip(result.log.contact_link_names,
                                              result.estimate.in_contact[-1], strict=True) if on]
        assert sorted(visible) == sorted(estimated) and len(visible) >= 4
        save_screenshot(browser, tmp_path, "fingertip_recording.png")
    finally:
        browser.close()
    assert np.isfinite(result.estimate.X_PO).all()

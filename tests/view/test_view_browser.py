"""The viewer in a real browser: headless Chromium (software WebGL) draws the scene, and the
picture changes when the time slider moves. Skipped with a reason when chromium is not installed."""

import shutil
import subprocess
import time

import numpy as np
import pytest
import viser
from run_dir import write_run

from d2gslam_warp.replay import load_run
from d2gslam_warp.view.content import read_run_view
from d2gslam_warp.view.server import RunViewer

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium)")
SIZE = (320, 240)


def wait_for_client(server: viser.ViserServer, seconds: float):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        clients = server.get_clients()
        if clients:
            return next(iter(clients.values()))
        time.sleep(0.2)
    raise AssertionError(f"no browser connected within {seconds} s")


@pytest.fixture
def browser_viewer(tmp_path):
    run = write_run(tmp_path / "run")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    viewer = RunViewer(server, read_run_view(load_run(run, "cpu"), run, None))
    browser = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", f"--window-size={SIZE[0]},{SIZE[1]}", f"--user-data-dir={tmp_path / 'profile'}",
         "--remote-debugging-port=0", f"http://127.0.0.1:{server.get_port()}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield viewer, wait_for_client(server, 60.0)
    finally:
        browser.kill()
        browser.wait()
        viewer.close()
        server.stop()


def test_the_browser_draws_the_map_and_redraws_it_when_the_slider_moves(browser_viewer):
    viewer, client = browser_viewer
    client.camera.position = (0.0, -0.6, 0.6)
    client.camera.look_at = (0.0, 0.0, 2.4)
    client.camera.up_direction = (0.0, -1.0, 0.0)
    time.sleep(2.0)
    first = client.get_render(height=SIZE[1], width=SIZE[0])
    assert first.shape[:2] == (SIZE[1], SIZE[0])
    spread = first.reshape(-1, first.shape[2])[:, :3].astype(np.float32).std(axis=0).max()
    assert spread > 5.0, f"blank render (colour std {spread:.1f})"
    viewer.slider.value = 5
    time.sleep(2.0)
    second = client.get_render(height=SIZE[1], width=SIZE[0])
    changed = np.abs(second[..., :3].astype(np.int16) - first[..., :3].astype(np.int16)).max(axis=2) > 10
    assert changed.mean() > 0.002, f"only {100 * changed.mean():.3f} % of the pixels changed"

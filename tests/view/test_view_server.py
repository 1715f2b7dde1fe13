"""The viewer's viser scene, read by a websocket client as a browser would receive it."""

import time

import numpy as np
import pytest
import viser
from run_dir import DT, FRAMES, write_inputs, write_run
from ws_client import SceneClient

from d2gslam_warp.replay import load_run
from d2gslam_warp.view.content import read_run_view
from d2gslam_warp.view.server import RunViewer, open_viewer


@pytest.fixture
def serve(tmp_path):
    """serve(view kwargs) -> (viewer, client); everything is stopped after the test."""
    opened = []

    def start(with_dynamic=True, data=False, **kwargs):
        run = write_run(tmp_path / f"run{len(opened)}", with_dynamic=with_dynamic)
        inputs = write_inputs(tmp_path / f"data{len(opened)}", np.eye(4)) if data else None
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        viewer = RunViewer(server, read_run_view(load_run(run, "cpu"), run, inputs), **kwargs)
        client = SceneClient(server.get_port())
        opened.append((server, viewer, client))
        client.read(5.0)
        return viewer, client

    yield start
    for server, viewer, client in opened:
        client.close()
        viewer.close()
        server.stop()


def test_the_scene_holds_maps_trajectories_and_frustums(serve):
    viewer, client = serve(data=True)
    assert client.names("GaussianSplatsMessage") == {"/map/static", "/map/dynamic"}
    assert client.names("LineSegmentsMessage") == {"/trajectory/estimated", "/trajectory/ground_truth"}
    assert client.names("CameraFrustumMessage") == {f"/frames/{i}" for i in range(FRAMES)} | {"/frames/current"}
    sliders = [m for m in client.messages if m["type"] == "GuiSliderMessage"]
    assert len(sliders) == 1 and sliders[0]["value"] == 0 and sliders[0]["props"]["max"] == FRAMES - 1


def test_points_mode_and_a_run_without_dynamic_map(serve):
    viewer, client = serve(with_dynamic=False, points=True)
    assert client.names("PointCloudMessage") == {"/map/static"}
    assert client.names("GaussianSplatsMessage") == set()
    assert "/trajectory/ground_truth" not in client.names("LineSegmentsMessage")


def test_moving_the_time_slider_reslices_the_dynamic_map(serve):
    viewer, client = serve()
    viewer.slider.value = 3
    new = client.read(3.0)
    assert viewer.frame == 3
    assert "/map/dynamic" in client.names("GaussianSplatsMessage", new)
    assert "/frames/current" in client.names("CameraFrustumMessage", new)
    assert f"t = {3 * DT:.3f} s" in viewer.clock.content
    viewer.step(-4)
    assert viewer.frame == FRAMES - 1


def test_play_advances_the_frame_and_pause_stops_it(serve):
    viewer, client = serve(fps=20.0)
    viewer.toggle_play()
    seen, end = set(), time.monotonic() + 2.0
    while time.monotonic() < end:
        seen.add(viewer.frame)
        time.sleep(0.01)
    viewer.toggle_play()
    time.sleep(0.2)
    paused = viewer.frame
    time.sleep(0.5)
    assert len(seen) >= 3 and viewer.frame == paused


@pytest.mark.parametrize("kwargs, key", [({"port": 70000}, "--port"), ({"fps": 0.0}, "--fps"),
                                         ({"run_dir": "/nonexistent-run"}, "/nonexistent-run")])
def test_bad_viewer_arguments_are_named(tmp_path, kwargs, key):
    from d2gslam_warp.errors import InputError

    args = {"run_dir": str(write_run(tmp_path / "run")), "data_dir": None, "host": "127.0.0.1", "port": 0,
            "device": "cpu", "points": False, "fps": 10.0, **kwargs}
    with pytest.raises(InputError, match=key):
        open_viewer(**args)


@pytest.mark.parametrize("args, needle", [(["--port", "65535"], "127.0.0.1:65535 (--port): cannot listen"),
                                          (["--host", "no-such-host.invalid"], "--host 'no-such-host.invalid': "
                                                                               "cannot resolve the host")])
def test_a_viewer_that_cannot_listen_fails_at_once_in_one_line(tmp_path, args, needle):
    """A port in use at the top of the range, an unknown host: one line, exit status 2, within
    seconds (the server's own thread would have failed and left the command waiting)."""
    import socket
    import subprocess
    import sys

    run = write_run(tmp_path / "run")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 65535))
        taken.listen()
        result = subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", "view", str(run), "--host", "127.0.0.1",
                                 *args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if not line.startswith("Warp CUDA warning")]
    assert len(lines) == 1 and lines[0].startswith(f"d2gslam: error: {needle}"), result.stderr

"""The live viewer of a running pipeline: throttled redraws that a browser-side client receives."""

import time

import viser
from ws_client import SceneClient

from d2gslam_warp.config import load_config
from d2gslam_warp.run import run
from d2gslam_warp.view.live import LiveView


def test_a_redraw_waits_budget_times_its_own_cost():
    view = LiveView(None, budget=20.0, min_period=0.1)
    assert view.due()
    view.last_cost, view.last_end = 0.5, time.perf_counter()
    assert not view.due()
    view.last_end -= 9.0
    assert not view.due()
    view.last_end -= 2.0
    assert view.due()


def test_the_running_pipeline_is_drawn_live(mover_synthetic, tmp_path):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    client = SceneClient(server.get_port())
    try:
        config = load_config(None, ["run.progress=false", "data.max_frames=4", "tracking.iterations=10",
                                    "mapping.iterations=10", "dynamic.iterations=5"])
        metrics = run(config, mover_synthetic, tmp_path / "out", viewer=LiveView(server, min_period=0.0))
        client.read(5.0)
    finally:
        client.close()
        server.stop()
    assert {"/map/static"} <= client.names("GaussianSplatsMessage")
    assert client.names("LineSegmentsMessage") == {"/trajectory/estimated"}
    assert client.names("CameraFrustumMessage") == {"/frames/current"}
    assert metrics["viewer"]["redraws"] >= 2
    assert metrics["viewer"]["share_of_run"] < 0.1

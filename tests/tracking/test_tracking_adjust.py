"""Bundle adjustment inside the pipeline: keyframes move, the frames and Gaussians they anchor move with them."""

import torch

from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline


def test_final_pass_moves_frames_and_gaussians_with_their_keyframes(static_synthetic):
    config = load_config(None, ["run.progress=false", "dba.enabled=true", "mapping.keyframe_every=2",
                                "tracking.iterations=20", "mapping.iterations=10", "separation.enabled=false"])
    seq = open_sequence(static_synthetic, config.data, config.camera)
    pipeline = Pipeline(config, "cpu")
    for i in range(7):
        pipeline.process(Observation.from_frame(seq[i], seq.intrinsics, "cpu"))
    view = pipeline.view()
    assert len(view.keyframes()) >= 3 and view.bundle_adjustment_summary(None, 0.0)["edges"] >= 2
    kf_before = view.keyframe_poses_wc().clone()
    frames = view.frame_indices()
    relative = [se3_inverse(kf_before[view.keyframe_of(i)]) @ T for i, T in zip(frames, view.poses_wc())]
    means, anchors = view.static_gaussians().means.clone(), view.static_anchors()
    final = pipeline.finish()
    assert final is not None and final.report is not None and final.report.accepted >= 1
    kf_after = view.keyframe_poses_wc()
    assert torch.allclose(kf_after[0], kf_before[0], atol=1e-6), "the first keyframe is held fixed"
    assert (kf_after[1:, :3, 3] - kf_before[1:, :3, 3]).norm(dim=1).max() > 1e-5, "nothing moved"
    for i, T, rel in zip(frames, view.poses_wc(), relative):
        assert torch.allclose(se3_inverse(kf_after[view.keyframe_of(i)]) @ T, rel, atol=1e-4), f"frame {i}"
    motion = final.motion
    assert torch.allclose(motion @ kf_before, kf_after, atol=1e-4)
    for k in range(len(view.keyframes())):
        own = anchors == k
        expected = means[own] @ motion[k, :3, :3].T + motion[k, :3, 3]
        assert torch.allclose(view.static_gaussians().means[own], expected, atol=1e-5), f"keyframe {k}'s Gaussians"

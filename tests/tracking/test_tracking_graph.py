"""The keyframe graph: a new keyframe joins its window and overlapping older keyframes, and only those."""

import numpy as np

from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.tracking.graph import KeyframeGraph


def graph_of(seq, frames, poses, window, long_edges):
    cfg = load_config(None, [f"dba.window={window}", f"dba.long_edges={long_edges}"]).dba
    graph = KeyframeGraph(cfg, seq.intrinsics, stride=2, flow_scale=0.1)
    joined = []
    for k, i in enumerate(frames):
        f = seq[i]
        joined.append(graph.add(f.rgb, f.depth, None, poses[:k + 1]))
    return graph, joined


def test_window_and_long_edges_join_only_overlapping_keyframes(static_synthetic):
    config = load_config(None, [])
    seq = open_sequence(static_synthetic, config.data, config.camera)
    frames = [0, 3, 6, 9, 12]
    poses = np.stack([seq[i].T_wc_gt for i in frames])
    _, joined = graph_of(seq, frames, poses, window=2, long_edges=1)
    assert joined == [[], [0], [1, 0], [2, 1], [3, 2]]
    turned = poses.copy()
    turned[4] = poses[4] @ np.diag([-1.0, 1.0, -1.0, 1.0])  # keyframe 4 looks the other way
    assert np.allclose(np.linalg.det(turned[4][:3, :3]), 1.0)
    graph, joined = graph_of(seq, frames, turned, window=3, long_edges=2)
    assert joined[4] == []
    assert all(4 not in edge for edge in graph.edges)
    assert graph.overlap(4, 3, turned) == 0.0 and graph.overlap(1, 0, turned) > 0.9

"""Reconstruction metrics of a mesh against a ground-truth mesh (the NICE-SLAM / Co-SLAM protocol).

Both meshes are sampled uniformly by area (``samples`` points each, fixed seed). With ``d(p, S)``
the distance from a point to the nearest sample of the other surface:

* accuracy: mean ``d`` from the reconstruction's samples to the ground truth, metres;
* completion: mean ``d`` from the ground truth's samples to the reconstruction, metres;
* completion ratio: share of ground-truth samples within ``cr_threshold`` (5 cm) of it;
* precision / recall / F-score at ``f_threshold`` (1 cm): share of reconstruction samples near
  the ground truth, of ground-truth samples near the reconstruction, and their harmonic mean;
* depth L1: mean ``|depth_rec - depth_gt|`` of the two meshes ray-cast at given camera poses,
  over the pixels where both are hit, metres.
"""

import numpy as np

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.open3d_loader import import_open3d
from d2gslam_warp.progress import track


def sample_points(vertices: np.ndarray, triangles: np.ndarray, samples: int, seed: int = 0) -> np.ndarray:
    """[samples, 3] float64 points uniform by area on a triangle mesh ([V, 3] vertices, [T, 3] indices)."""
    rng = np.random.default_rng(seed)
    a, b, c = (vertices[triangles[:, i]].astype(np.float64) for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(len(triangles), size=samples, p=area / area.sum())
    u, v = rng.random(samples), rng.random(samples)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    return a[pick] + u[:, None] * (b[pick] - a[pick]) + v[:, None] * (c[pick] - a[pick])


def nearest_distances(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """[N] distance from each point [N, 3] to the nearest of ``reference`` [M, 3], metres (Open3D KD-tree)."""
    o3d = import_open3d()

    def cloud(p):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(p, np.float64)))

    return np.asarray(cloud(points).compute_point_cloud_distance(cloud(reference)))


def surface_metrics(rec: np.ndarray, gt: np.ndarray, f_threshold: float = 0.01, cr_threshold: float = 0.05) -> dict:
    """Accuracy, completion, completion ratio, precision, recall and F-score of samples ``rec``
    [N, 3] of a reconstruction against samples ``gt`` [M, 3] of the ground truth (module docstring)."""
    to_gt, to_rec = nearest_distances(rec, gt), nearest_distances(gt, rec)
    precision, recall = float((to_gt < f_threshold).mean()), float((to_rec < f_threshold).mean())
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"accuracy_m": float(to_gt.mean()), "completion_m": float(to_rec.mean()),
            "completion_ratio": float((to_rec < cr_threshold).mean()), "precision": precision, "recall": recall,
            "fscore": f, "f_threshold_m": f_threshold, "cr_threshold_m": cr_threshold}


def raycast_depth(vertices: np.ndarray, triangles: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """[H, W] float64 depth (along the camera axis, metres; inf where nothing is hit) of a mesh seen
    from the camera-to-world pose ``T_wc`` [4, 4] (pixel centres at integers)."""
    o3d = import_open3d()

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
    d_c = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)  # depth-1 rays
    d_w = d_c @ T_wc[:3, :3].T
    origin = np.broadcast_to(T_wc[:3, 3], d_w.shape)
    rays = o3d.core.Tensor(np.concatenate([origin, d_w], axis=-1).astype(np.float32))
    return scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)


def depth_l1(rec: tuple[np.ndarray, np.ndarray], gt: tuple[np.ndarray, np.ndarray], poses_wc: np.ndarray,
             intr: Intrinsics, progress: bool = False) -> float:
    """Mean |depth difference| of two meshes ((vertices, triangles) each) ray-cast at ``poses_wc``
    [N, 4, 4], over the pixels both hit; NaN when there are none. ``progress``: a progress bar
    over the poses on stderr."""
    diffs = []
    for T_wc in track(poses_wc, len(poses_wc), "ray-casting both meshes", progress):
        a, b = raycast_depth(*rec, T_wc, intr), raycast_depth(*gt, T_wc, intr)
        both = np.isfinite(a) & np.isfinite(b)
        diffs.append(np.abs(a[both] - b[both]))
    joined = np.concatenate(diffs) if diffs else np.zeros(0)
    return float(joined.mean()) if joined.size else float("nan")

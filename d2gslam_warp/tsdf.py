"""``d2gslam mesh``: a triangle mesh of a run's static map by TSDF fusion of its rendered depth.

Every frame of the run is rendered from the static Gaussians alone at its estimated pose
(``replay.load_run``); the expected depth of pixels whose alpha reaches ``MIN_ALPHA`` and the
rendered colour are fused into an Open3D ``VoxelBlockGrid`` (truncated signed distance, weight,
colour; on the CPU), and marching cubes extracts the mesh, in the run's world frame (frame 0's
camera), metres. Written to ``OUT/mesh.ply`` (binary PLY with vertex colours and normals).
"""

import os
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.io.atomic import replaced_atomically
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.open3d_loader import import_open3d
from d2gslam_warp.progress import single_step, track
from d2gslam_warp.render import Camera, render
from d2gslam_warp.replay import RunMaps

MIN_ALPHA = 0.5
"""A rendered pixel's depth is fused only where the static map covers it at least this much."""
BLOCK_RESOLUTION = 8
"""Voxels per side of a voxel block."""


def rendered_views(maps: RunMaps, device: str, progress: bool):
    """Yield ``(T_cw, depth, color)`` of every frame: [4, 4] float64 world-to-camera, [H, W]
    float32 metres (0 where the static map covers less than MIN_ALPHA), [H, W, 3] float32 in [0, 1]."""
    for i in track(range(len(maps.poses_wc)), len(maps.poses_wc), "fusing rendered depth", enabled=progress):
        T_cw = se3_inverse(torch.as_tensor(maps.poses_wc[i], dtype=torch.float32, device=device))
        with torch.no_grad():
            out = render(Camera(T_cw, maps.intrinsics), maps.static)
        depth = torch.where(out.alpha >= MIN_ALPHA, out.expected_depth(), torch.zeros_like(out.depth))
        yield (np.linalg.inv(maps.poses_wc[i]), depth.cpu().numpy().astype(np.float32),
               out.color.clamp(0, 1).cpu().numpy().astype(np.float32))


def fuse_static_map(maps: RunMaps, voxel: float, depth_max: float, device: str = "cpu", progress: bool = True):
    """The static map's mesh (``open3d.t.geometry.TriangleMesh``); see the module docstring.

    Args:
        voxel: TSDF voxel size, metres (the truncation is 4 voxels).
        depth_max: rendered depth beyond this is not fused, metres.
    """
    o3d = import_open3d()

    if not voxel > 0:
        raise InputError(f"--voxel: must be positive, got {voxel}")
    if not depth_max > 0:
        raise InputError(f"--depth-max: must be positive, got {depth_max}")
    cpu = o3d.core.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3d.core.float32, o3d.core.float32, o3d.core.float32),
        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=BLOCK_RESOLUTION, block_count=50000,
        device=cpu)
    K = o3d.core.Tensor(maps.intrinsics.K)
    for T_cw, depth, color in rendered_views(maps, device, progress):
        if not (depth > 0).any():
            continue
        depth_image = o3d.t.geometry.Image(o3d.core.Tensor(depth))
        extrinsic = o3d.core.Tensor(T_cw)
        blocks = grid.compute_unique_block_coordinates(depth_image, K, extrinsic, 1.0, depth_max, 4.0)
        grid.integrate(blocks, depth_image, o3d.t.geometry.Image(o3d.core.Tensor(color)), K, K, extrinsic, 1.0,
                       depth_max, 4.0)
    return grid.extract_triangle_mesh(weight_threshold=1.0)


def write_mesh(path: str | os.PathLike, mesh) -> None:
    """Write an ``open3d.t.geometry.TriangleMesh`` as binary PLY, atomically (temporary file, rename)."""
    o3d = import_open3d()

    with replaced_atomically(path) as tmp:
        if not o3d.t.io.write_triangle_mesh(str(tmp), mesh):
            raise InputError(f"{path}: could not write the mesh")


def read_mesh_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [V, 3] float64 and triangles [T, 3] int64 of a mesh file (PLY, OBJ, ...)."""
    o3d = import_open3d()

    mesh = o3d.io.read_triangle_mesh(str(path))
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(triangles) == 0:
        raise InputError(f"{path}: no triangles (unreadable or empty mesh)")
    return vertices, triangles


def nearest_point_scores(rec: tuple[np.ndarray, np.ndarray], gt: tuple[np.ndarray, np.ndarray], samples: int,
                         progress: bool) -> dict:
    """``eval.mesh.surface_metrics`` of ``samples`` points on each mesh ((vertices, triangles)),
    under a progress bar."""
    from d2gslam_warp.eval.mesh import sample_points, surface_metrics

    return single_step(lambda: surface_metrics(sample_points(*rec, samples), sample_points(*gt, samples)),
                       f"scoring the mesh: nearest points of {samples} samples both ways", progress)


def mesh_run(run_dir: str | os.PathLike, data_dir: str | os.PathLike | None, voxel: float, depth_max: float,
             samples: int, device: str = "cpu", progress: bool = True) -> dict:
    """Write ``OUT/mesh.ply``; with the input folder holding ``mesh.ply`` (the synthetic generator's
    static room) and ``groundtruth.txt``, also score it (``eval/mesh.py``) into ``OUT/mesh_metrics.json``
    and return the scores (else an empty dict). The ground-truth mesh is moved into the run's frame
    through the first frame, whose estimated pose defines that frame: ``T_run_gt = T_wc_run[0]
    inverse(T_wc_gt[0])`` (an SE(3) fit of the trajectories, as for the ATE, leaves the rotation about
    a short, nearly straight path poorly fixed).

    The run directory is claimed while the mesh is made (``io/claim.py``), and its two files are
    replaced together: the old ``mesh_metrics.json`` goes before the new ``mesh.ply`` is written,
    so a score never sits beside a mesh it was not computed from."""
    from d2gslam_warp.device import check_device
    from d2gslam_warp.eval.mesh import depth_l1
    from d2gslam_warp.eval.trajectory import match_trajectories
    from d2gslam_warp.io.claim import claim_folder
    from d2gslam_warp.io.trajectory import read_tum_trajectory, write_text_atomic
    from d2gslam_warp.replay import load_run

    check_device(device, "--device")
    import_open3d()  # before any work: a missing library is a one-line error, not a failure at the end
    if samples < 1:
        raise InputError(f"--samples: must be >= 1, got {samples}")
    gt_mesh = None
    if data_dir is not None:
        data = Path(data_dir)
        for name in ("mesh.ply", "groundtruth.txt"):
            if not (data / name).is_file():
                raise InputError(f"--data {data}: no {name} (a ground-truth mesh comes with 'd2gslam generate "
                                 "synthetic' sequences)")
        gt_mesh = read_mesh_arrays(data / "mesh.ply")
    maps = load_run(run_dir, device)
    if gt_mesh is not None:
        t_gt, T_gt = read_tum_trajectory(Path(data_dir) / "groundtruth.txt")
        run_first, gt_first = match_trajectories(maps.timestamps[:1], maps.poses_wc[:1], t_gt, T_gt, 0.02, 1,
                                                 ("the run's first frame", str(Path(data_dir) / "groundtruth.txt")))
        T_run_gt = run_first[0] @ np.linalg.inv(gt_first[0])
    out = Path(run_dir)
    with claim_folder(out, "mesh", fresh=False):
        mesh = fuse_static_map(maps, voxel, depth_max, device, progress)
        scores = {}
        if gt_mesh is not None:
            gt_vertices = gt_mesh[0] @ T_run_gt[:3, :3].T + T_run_gt[:3, 3]
            rec = (mesh.vertex.positions.numpy().astype(np.float64), mesh.triangle.indices.numpy().astype(np.int64))
            if len(rec[1]) == 0:
                raise InputError(f"{out}: the static map gave an empty mesh (nothing rendered within --depth-max)")
            scores = nearest_point_scores(rec, (gt_vertices, gt_mesh[1]), samples, progress)
            scores["depth_l1_m"] = depth_l1(rec, (gt_vertices, gt_mesh[1]), maps.poses_wc, maps.intrinsics, progress)
            scores.update({"voxel_m": voxel, "samples": samples, "vertices": int(len(rec[0])),
                           "triangles": int(len(rec[1]))})
        (out / "mesh_metrics.json").unlink(missing_ok=True)
        write_mesh(out / "mesh.ply", mesh)
        if scores:
            write_text_atomic(out / "mesh_metrics.json", json_text(scores))
    return scores

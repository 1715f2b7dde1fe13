"""Inserting ray-cast moving objects into a real static TUM clip at its ground-truth poses.

The movers are rigid textured spheres and boxes placed in front of the camera of the clip's
middle frame (the reference frame), closer than that frame's median depth, and moving for the
whole clip in the reference camera's frame; they are placed so that their centres stay in view
along the whole camera path. (Anchoring at the middle rather than the first frame halves the
largest approach of a camera that walks towards the scene, as in fr1/xyz.) They are ray-cast
with the clip's pinhole intrinsics (lens distortion ignored: the inserted pixels are
ideal-pinhole renderings) at each frame's interpolated ground-truth pose.
A pixel takes the mover's colour and depth where the mover's 16-bit depth is smaller than the
real one or the real depth is invalid (0); everywhere else colour and depth are the source
values unchanged. The motion mask is the set of those pixels (plus the source's own mask, if
it has one, where nothing was inserted). Movers may pass through real geometry: only the
visible parts are drawn. ``--case`` picks harder movers (``insert_cases.py``): boxes resting on
the real desk, slow ones, movers entering from the border.
"""

import os
from pathlib import Path

import numpy as np

from d2gslam_warp.data.frame import Frame
from d2gslam_warp.data.synthetic.insert_cases import (
    INSERT_CASES,
    MOVER_CYCLES_PER_M,
    entering_movers,
    resting_boxes,
)
from d2gslam_warp.data.synthetic.raycast import cast_primitives, pixel_directions, world_rays
from d2gslam_warp.data.synthetic.scene import (
    MAX_PLACEMENT_TRIES,
    Mover,
    axis_angle_matrices,
    clearance,
    poses,
    random_rotation,
    random_texture,
    sequence_time,
    shade,
)
from d2gslam_warp.data.synthetic.writer import (
    DEPTH_SCALE,
    TumFolderWriter,
    objects_document,
    quantise_depth,
)
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.claim import fresh_output
from d2gslam_warp.progress import track

MAX_OBJECTS = 4
DEPTH_FRACTION = (0.5, 0.8)
"""Range of the movers' anchor depth, as a fraction of the reference frame's median depth."""
INSERT_MARGIN_M = 0.02
"""Smallest gap between the bounding spheres of two inserted movers, metres."""
CAMERA_MARGIN = 0.3
"""Smallest gap between a mover's bounding sphere and a camera centre, as a fraction of the
movers' anchor depth."""
VIEW_BORDER = 0.1
"""A mover's centre must stay this fraction of the image size away from the image border."""


def inserted_mover(rng: np.random.Generator, i: int, anchor_c: np.ndarray, size: float, lane: float,
                   s: np.ndarray, T_wc_ref: np.ndarray) -> Mover:
    """One mover bobbing around an anchor in the reference camera's frame and spinning.

    Args:
        rng: drawn from in a fixed order.
        i: its position in the list; even: sphere of radius ``size``, odd: box of half extents
            ``size * (0.85, 0.7, 0.75)``.
        anchor_c: [3] float64 anchor in the reference camera's frame, metres.
        size: metres.
        lane: lateral spacing of the anchors, metres (sets the sideways amplitude).
        s: [N] float64 normalised time.
        T_wc_ref: [4, 4] float64 pose of the reference camera.
    """
    z0 = anchor_c[2]
    f = rng.uniform(0.5, 1.2, 3)
    phase = rng.uniform(0.0, 2.0 * np.pi, 3)
    amplitude = np.array([0.15 * lane, 0.06 * z0, 0.06 * z0])
    centre_c = anchor_c + amplitude * np.sin(2.0 * np.pi * f * s[:, None] + phase)  # [N, 3] reference camera
    spin = rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 4.0)
    R_c = random_rotation(rng) @ axis_angle_matrices(rng.normal(size=3), spin * s)
    if i % 2 == 0:
        shape, extent = "sphere", (float(size),)
    else:
        shape, extent = "box", tuple(float(h) for h in size * np.array([0.85, 0.7, 0.75]))
    return Mover(f"inserted_{i + 1}", shape, extent, "moving", T_wc_ref @ poses(R_c, centre_c),
                 random_texture(rng, MOVER_CYCLES_PER_M))


def stays_in_view(mover: Mover, T_wc: np.ndarray, intrinsics: Intrinsics) -> bool:
    """Whether the mover's centre projects inside the image, VIEW_BORDER from its edges, in
    every frame.

    Args:
        mover: with N poses.
        T_wc: [N, 4, 4] float64 camera-to-world poses.
        intrinsics: camera of the clip.
    """
    T_cw = np.linalg.inv(T_wc)
    p = np.einsum("nij,nj->ni", T_cw[:, :3, :3], mover.T_wo[:, :3, 3]) + T_cw[:, :3, 3]  # [N, 3]
    if np.any(p[:, 2] <= 0.0):
        return False
    u = intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx
    v = intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy
    bu, bv = VIEW_BORDER * intrinsics.width, VIEW_BORDER * intrinsics.height
    return bool(np.all((u >= bu) & (u <= intrinsics.width - 1 - bu) & (v >= bv) & (v <= intrinsics.height - 1 - bv)))


def inserted_movers(rng: np.random.Generator, T_wc: np.ndarray, reference: int, median_depth: float,
                    intrinsics: Intrinsics, count: int) -> tuple[Mover, ...] | None:
    """Movers side by side across the reference view, each bobbing and spinning independently.

    Anchors lie in the reference camera's frame at a depth ``z0`` drawn from DEPTH_FRACTION times
    ``median_depth``, on a grid over the middle half of the image (one row of one or two, two
    rows of two for three or four), neighbours 15 % nearer in a checkerboard; spheres and boxes
    alternate, about 9 % of ``z0`` in size (less when there are more than two). Draws repeat
    until bounding spheres keep INSERT_MARGIN_M apart and ``CAMERA_MARGIN * z0`` from every
    camera centre, and every centre stays in view.

    Args:
        rng: drawn from in a fixed order.
        T_wc: [N, 4, 4] float64 camera-to-world ground-truth poses.
        reference: index of the reference frame.
        median_depth: metres, median valid depth of the reference frame.
        intrinsics: camera of the clip.
        count: number of movers, 1..MAX_OBJECTS.

    Returns:
        ``count`` movers with world poses for all N frames, or None if MAX_PLACEMENT_TRIES draws
        all failed (a camera path that leaves no room in front of it).
    """
    s = sequence_time(len(T_wc))
    cols, rows = (count, 1) if count <= 2 else (2, 2)
    for _ in range(MAX_PLACEMENT_TRIES):
        z0 = rng.uniform(*DEPTH_FRACTION) * median_depth
        half_width = 0.5 * z0 * (intrinsics.width / 2.0) / intrinsics.fx
        half_height = 0.5 * z0 * (intrinsics.height / 2.0) / intrinsics.fy
        lane = 2.0 * half_width / cols
        size = 0.09 * z0 * min(1.0, np.sqrt(2.0 / count)) * rng.uniform(0.9, 1.1)
        movers = []
        for i in range(count):
            r, c = divmod(i, cols)
            anchor = np.array([-half_width + (c + 0.5) * lane, -half_height + (r + 0.5) * 2.0 * half_height / rows,
                               z0 * (1.0 - 0.15 * ((r + c) % 2))])
            movers.append(inserted_mover(rng, i, anchor, size, lane, s, T_wc[reference]))
        movers = tuple(movers)
        if (clearance(movers, T_wc, None, margin=INSERT_MARGIN_M, camera_margin=CAMERA_MARGIN * z0) >= 0.0
                and all(stays_in_view(m, T_wc, intrinsics) for m in movers)):
            return movers
    return None


def composite(rgb: np.ndarray, depth: np.ndarray, mover_rgb: np.ndarray,
              mover_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw movers over a real frame where they are nearer or the real depth is missing.

    Args:
        rgb: [H, W, 3] uint8 real colour.
        depth: [H, W] uint16 real depth units (0 = invalid).
        mover_rgb: [H, W, 3] uint8 mover colour.
        mover_depth: [H, W] uint16 mover depth units (0 = no mover).

    Returns:
        ``(rgb, depth, drawn)``: composited [H, W, 3] uint8 and [H, W] uint16, and [H, W] bool
        pixels that took the mover's values.
    """
    drawn = (mover_depth > 0) & ((mover_depth < depth) | (depth == 0))
    return np.where(drawn[..., None], mover_rgb, rgb), np.where(drawn, mover_depth, depth), drawn


def insert_frame(frame: Frame, k: int, movers: tuple[Mover, ...], intrinsics: Intrinsics,
                 directions_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast the movers at frame ``k`` and composite them into the real frame.

    Args:
        frame: the source frame with its ground-truth pose.
        k: its index (selects the movers' poses).
        movers: the inserted objects.
        intrinsics: camera of the clip.
        directions_c: [H * W, 3] float64 pixel-centre ray directions.

    Returns:
        ``(rgb, depth, mask)``: [H, W, 3] uint8, [H, W] uint16 depth units and [H, W] bool
        motion mask.
    """
    shape = (intrinsics.height, intrinsics.width)
    origin, d = world_rays(frame.T_wc_gt, directions_c)
    hits = cast_primitives(origin, d, [m.primitive(k) for m in movers])
    mover_rgb = shade(hits, tuple(m.texture for m in movers), directions_c, intrinsics.fx).reshape(*shape, 3)
    mover_depth = quantise_depth(hits.depth.reshape(shape))
    # float32 metres of a 16-bit image times the same scale round back to the exact units.
    real_depth = np.rint(frame.depth.astype(np.float64) * DEPTH_SCALE).astype(np.uint16)
    rgb, depth, drawn = composite(frame.rgb, real_depth, mover_rgb, mover_depth)
    moving_ids = [i for i, m in enumerate(movers) if m.moving[k]]
    mask = drawn & np.isin(hits.index.reshape(shape), moving_ids)
    if frame.motion_mask_gt is not None:
        mask |= frame.motion_mask_gt & ~drawn
    return rgb, depth, mask


def case_movers(case: str, rng: np.random.Generator, T_wc: np.ndarray, reference: int, ref_depth: np.ndarray,
                intrinsics: Intrinsics, count: int) -> tuple[Mover, ...] | None:
    """The movers of an insert case (``insert_cases.py``; ``default``: ``inserted_movers``), or
    None where there is no room for them."""
    if case in ("contact", "slow"):
        return resting_boxes(rng, ref_depth, intrinsics, T_wc[reference], len(T_wc), count, case == "slow")
    movers = inserted_movers(rng, T_wc, reference, float(np.median(ref_depth[ref_depth > 0])), intrinsics, count)
    if case == "default" or movers is None:
        return movers
    T_cw_ref = np.linalg.inv(T_wc[reference])
    anchors = np.stack([T_cw_ref[:3, :3] @ m.T_wo[-1, :3, 3] + T_cw_ref[:3, 3] for m in movers])
    size = movers[0].size[0]
    entering = entering_movers(rng, anchors, size, intrinsics, T_wc[reference], len(T_wc))
    far_enough = clearance(entering, T_wc, None, margin=INSERT_MARGIN_M, camera_margin=CAMERA_MARGIN * anchors[0, 2])
    return entering if far_enough >= 0.0 else None


def generate_insert(src_dir: str | os.PathLike, out_dir: str | os.PathLike, seed: int = 0, objects: int = 2,
                    progress: bool = True, max_frames: int | None = None, case: str = "default") -> Path:
    """Write ``src_dir`` with moving objects inserted to ``out_dir`` (same layout as synthetic).

    Args:
        src_dir: a static TUM-layout folder with ground truth (intrinsics from its
            intrinsics.json or its freiburg1|2|3 name), 16-bit depth at 5000 units per metre.
        out_dir: output folder; must not exist or be empty. Written atomically.
        seed: selects the movers' sizes, paths and textures.
        objects: number of movers, 1..MAX_OBJECTS.
        progress: report progress on stderr.
        max_frames: use only the first frames of the source (None: all).
        case: the movers, one of INSERT_CASES (``insert_cases.py``).

    Returns:
        The output folder.

    Raises:
        InputError: bad arguments, an unreadable source, a frame without ground truth, a middle
            frame without valid depth (or, for ``contact`` and ``slow``, without a support plane), no
            room for the movers, or a non-empty ``out_dir``.
    """
    if case not in INSERT_CASES:
        raise InputError(f"--case: insert takes one of {', '.join(INSERT_CASES)}, got {case!r}")
    if not 1 <= objects <= MAX_OBJECTS:
        raise InputError(f"--objects: must be 1..{MAX_OBJECTS}, got {objects}")
    if seed < 0:
        raise InputError(f"--seed: must be >= 0, got {seed}")
    src = Path(src_dir)
    seq = open_tum_sequence(src, max_frames=max_frames, depth_scale=DEPTH_SCALE)
    T_wc = seq.gt_poses()
    if T_wc is None:
        raise InputError(f"{src}: some rgb frames have no ground-truth pose (groundtruth.txt missing or "
                         f"not covering them)")
    reference = len(seq) // 2
    ref_depth = seq[reference].depth
    valid = ref_depth[ref_depth > 0]
    if len(valid) == 0:
        raise InputError(f"{seq.records[reference].depth_path}: the middle frame has no valid depth")
    intrinsics = seq.intrinsics
    movers = case_movers(case, np.random.default_rng([seed, 2]), T_wc, reference, ref_depth, intrinsics, objects)
    if movers is None:
        raise InputError(f"{src}: cannot place {objects} movers clear of the camera path")
    directions_c = pixel_directions(intrinsics)
    with fresh_output(out_dir, "generate insert") as tmp:
        writer = TumFolderWriter(tmp)
        for k in track(range(len(seq)), len(seq), "inserting movers", progress):
            frame = seq[k]
            writer.add(frame.timestamp, *insert_frame(frame, k, movers, intrinsics, directions_c))
        generator = {"mode": "insert", "case": case, "source": str(src.resolve()), "seed": seed, "objects": objects,
                     "max_frames": max_frames, "frames": len(seq), "width": intrinsics.width,
                     "height": intrinsics.height, "depth_scale": DEPTH_SCALE,
                     "movers_camera": "pinhole with the source intrinsics, distortion ignored"}
        writer.finish(T_wc, intrinsics, objects_document(movers, seq.timestamps, None), generator)
    return Path(out_dir)

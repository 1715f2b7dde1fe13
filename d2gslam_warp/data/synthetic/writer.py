"""Writing a generated sequence in the TUM layout (into the folder that
:func:`d2gslam_warp.io.claim.fresh_output` gives, so all at once or not at all).

A folder holds ``rgb/<ts>.png`` (8-bit colour), ``depth/<ts>.png`` (16-bit, metres * 5000, 0 =
invalid), ``masks/<ts>.png`` (8-bit, 255 = a moving object is the nearest surface), the lists
``rgb.txt``, ``depth.txt`` and ``masks.txt``, ``groundtruth.txt`` (camera-to-world at the frame
timestamps), ``intrinsics.json``, ``objects.json`` and ``generator.json``. ``<ts>`` is the frame
timestamp formatted ``%.6f``; the three images of a frame share it.
"""

from pathlib import Path

import cv2
import numpy as np

from d2gslam_warp.data.synthetic.scene import Mover
from d2gslam_warp.data.tum import intrinsics_json
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.image import write_image
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.io.trajectory import write_text_atomic, write_tum_trajectory

DEPTH_SCALE = 5000.0
"""Depth image units per metre."""
LISTS = (("rgb", "color images"), ("depth", "depth maps"), ("masks", "motion masks"))


def quantise_depth(depth: np.ndarray) -> np.ndarray:
    """16-bit depth image of metric depth.

    Args:
        depth: [H, W] float64 metres; 0, negative, non-finite or beyond 65535 / DEPTH_SCALE
            means invalid.

    Returns:
        [H, W] uint16 ``round(depth * DEPTH_SCALE)``, 0 where invalid.
    """
    finite = np.where(np.isfinite(depth), depth, 0.0)
    units = np.rint(finite * DEPTH_SCALE)
    return np.where((units > 0) & (units <= 65535), units, 0).astype(np.uint16)


def objects_document(movers: tuple[Mover, ...], timestamps: np.ndarray,
                     room: tuple[np.ndarray, np.ndarray] | None) -> dict:
    """The content of objects.json (keys described in the package docstring).

    Args:
        movers: the objects, poses for every frame.
        timestamps: [N] float64 frame timestamps, seconds.
        room: ``(room_min, room_max)`` [3] world corners in metres, or None.
    """
    objects = []
    for i, mover in enumerate(movers):
        size = {"radius": mover.size[0]} if mover.shape == "sphere" else {"half_extents": list(mover.size)}
        objects.append({"id": i + 1, "name": mover.name, "shape": mover.shape, **size, "motion": mover.motion,
                        "moving": mover.moving.tolist(), "T_wo": mover.T_wo.tolist()})
    room_doc = None if room is None else {"min": room[0].tolist(), "max": room[1].tolist()}
    return {"frames": len(timestamps), "timestamps": [round(float(t), 6) for t in timestamps],
            "room": room_doc, "objects": objects}


BOX_FACES = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [3, 7, 6], [3, 6, 2], [0, 4, 7], [0, 7, 3], [1, 2, 6], [1, 6, 5]])
"""Triangles of an axis-aligned box (two per face) over its corners, numbered around each z level:
(x, y) = (lo, lo), (hi, lo), (hi, hi), (lo, hi) at z = lo (0-3), then the same at z = hi (4-7)."""


def boxes_mesh_ply(boxes: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """ASCII PLY text of axis-aligned boxes ``[lo, hi]`` (metres): 8 vertices and the 12 triangles
    of BOX_FACES each."""
    vertices, faces = [], []
    for lo, hi in boxes:
        faces += [(a + len(vertices), b + len(vertices), c + len(vertices)) for a, b, c in BOX_FACES]
        for z in (lo[2], hi[2]):
            vertices += [(lo[0], lo[1], z), (hi[0], lo[1], z), (hi[0], hi[1], z), (lo[0], hi[1], z)]
    header = ["ply", "format ascii 1.0", "comment the static scene of the synthetic sequence, world frame, metres",
              f"element vertex {len(vertices)}", "property float x", "property float y", "property float z",
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    body = [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices] + [f"3 {a} {b} {c}" for a, b, c in faces]
    return "\n".join(header + body) + "\n"


def static_boxes(objects: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(lo, hi)`` world corners, metres, of the room and of every static (axis-aligned) box of an
    objects.json document."""
    room = objects["room"]
    boxes = [(np.asarray(room["min"]), np.asarray(room["max"]))]
    for o in objects["objects"]:
        if o["motion"] == "static":
            centre, half = np.asarray(o["T_wo"][0])[:3, 3], np.asarray(o["half_extents"])
            boxes.append((centre - half, centre + half))
    return boxes


class TumFolderWriter:
    """Writes frames into a folder, then the lists and metadata.

    Args:
        root: an empty folder (normally the one given by :func:`d2gslam_warp.io.claim.fresh_output`).
    """

    def __init__(self, root: Path):
        self.root = Path(root)
        for name, _ in LISTS:
            (self.root / name).mkdir()
        self.timestamps: list[float] = []

    def add(self, timestamp: float, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> None:
        """Write one frame's three images.

        Args:
            timestamp: seconds; the file names are ``f"{timestamp:.6f}.png"``.
            rgb: [H, W, 3] uint8 RGB (stored as BGR by OpenCV).
            depth: [H, W] uint16 depth units (metres * DEPTH_SCALE), 0 = invalid.
            mask: [H, W] bool, True where a moving object is the nearest surface.
        """
        name = f"{timestamp:.6f}.png"
        write_image(self.root / "rgb" / name, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        write_image(self.root / "depth" / name, depth)
        write_image(self.root / "masks" / name, np.where(mask, 255, 0).astype(np.uint8))
        self.timestamps.append(timestamp)

    def finish(self, T_wc: np.ndarray, intrinsics: Intrinsics, objects: dict, generator: dict) -> None:
        """Write the lists, ``groundtruth.txt``, the three JSON files and ``mesh.ply`` (the room and
        the static boxes).

        Args:
            T_wc: [N, 4, 4] float64 camera-to-world pose of every added frame.
            intrinsics: camera of the images.
            objects: content of objects.json.
            generator: content of generator.json (generation parameters).
        """
        for name, title in LISTS:
            lines = [f"# {title}", "# timestamp filename"]
            lines += [f"{t:.6f} {name}/{t:.6f}.png" for t in self.timestamps]
            write_text_atomic(self.root / f"{name}.txt", "\n".join(lines) + "\n")
        write_tum_trajectory(self.root / "groundtruth.txt", np.asarray(self.timestamps), T_wc,
                             header="ground truth trajectory (camera to world): timestamp tx ty tz qx qy qz qw")
        write_text_atomic(self.root / "intrinsics.json", intrinsics_json(intrinsics))
        write_text_atomic(self.root / "generator.json", json_text(generator, indent=1))
        write_text_atomic(self.root / "objects.json", json_text(objects, indent=None))
        if objects.get("room"):
            write_text_atomic(self.root / "mesh.ply", boxes_mesh_ply(static_boxes(objects)))

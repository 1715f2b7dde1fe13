"""Synthetic dynamic RGB-D data, the project's embedded default input.

Two generators write the same folder layout, so the TUM reader serves them like real data:

* :func:`generate_synthetic` ray-casts a textured room (an axis-aligned box seen from inside) with
  three rigid movers, seen by a smoothly moving hand-held-like camera: ``orbiter`` (a box that
  translates and tumbles throughout), ``sleeper`` (a sphere at rest for the first third, then
  rolling) and ``entrant`` (a box that starts outside the view and slides in). The camera is
  ``fx = fy = 0.8 * width``, ``cx = (width - 1) / 2``, ``cy = (height - 1) / 2``, no distortion,
  any size from 64x48 to 640x480. ``case`` swaps the movers for harder scenes of the same room
  and camera (``cases.py``: movers in contact with static surfaces, occlusion by a static pillar,
  static clutter without movers). Depth is exact for each pixel-centre ray (before the 16-bit
  quantisation of 0.2 mm and the optional Kinect-like noise and holes); colour is one sample of
  an analytically band-limited albedo texture at the same hit point (no supersampling).
* :func:`generate_insert` ray-casts moving spheres and boxes into a real static TUM clip at its
  ground-truth poses, with the clip's pinhole intrinsics (distortion ignored), leaving every
  pixel that the movers do not cover byte-identical to the source.

Rendering is an independent analytic ray caster in numpy float64, not the project's Gaussian
renderer.

Output folder (written to a temporary sibling and renamed when complete):

* ``rgb/<ts>.png`` 8-bit colour, ``depth/<ts>.png`` 16-bit (metres * 5000, 0 = invalid),
  ``masks/<ts>.png`` 8-bit motion mask (255 / 0); ``<ts>`` is the timestamp as ``%.6f``.
* ``rgb.txt``, ``depth.txt``, ``masks.txt``: ``timestamp path`` lines after ``#`` comments,
  the same timestamps in all three (30 Hz from 1000 s for synthetic data, the source's rgb
  timestamps for insert).
* ``groundtruth.txt``: TUM trajectory (``timestamp tx ty tz qx qy qz qw``) of ``T_wc``
  (camera-to-world) at every frame timestamp.
* ``intrinsics.json``: ``fx fy cx cy width height distortion``.
* ``generator.json``: the generation parameters (mode, seed, size, frames, noise options, ...).
* ``mesh.ply`` (synthetic only): the static room and static boxes as a triangle mesh (ASCII PLY, world frame of
  ``groundtruth.txt``, metres), the reference of ``d2gslam mesh --gt``.
* ``objects.json``: ``frames`` (N), ``timestamps`` ([N] seconds), ``room`` (``{"min": [3],
  "max": [3]}`` world corners of the room box in metres, or null for insert) and ``objects``, a
  list with, per mover: ``id`` (1-based), ``name``, ``shape`` (``"sphere"`` or ``"box"``),
  ``radius`` (sphere, metres) or ``half_extents`` (box, [3] metres, along the object axes),
  ``motion`` (``"moving"``, ``"static_then_moving"``, ``"entering"`` or ``"static"``), ``moving`` ([N] bool)
  and ``T_wo`` ([N][4][4] object-to-world pose per frame; the shape is centred on the object
  origin).

Motion mask definition: a pixel is set in frame k exactly when the nearest surface along its
pixel-centre ray belongs to a mover that is moving at frame k, i.e. whose pose at k differs from
its pose at k-1 or at k+1 (the ``moving`` flags). A mover at rest (the sleeper in the first third)
is static scene and not in the mask. Depth holes do not change the mask.

Public API: :func:`generate_synthetic`, :func:`generate_insert`.
"""

from d2gslam_warp.data.synthetic.generate import generate_synthetic
from d2gslam_warp.data.synthetic.insert import generate_insert

__all__ = ["generate_insert", "generate_synthetic"]

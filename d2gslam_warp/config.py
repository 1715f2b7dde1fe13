"""Typed run configuration: nested dataclasses loaded from YAML with ``a.b=value`` overrides.

Every field carries its documentation in ``metadata["help"]``; ``configs/README.md`` lists them
all. Loading is strict: an unknown key, a value of the wrong type or a value out of range is an
:class:`~d2gslam_warp.errors.InputError` naming the key (and the file it came from).
"""

import dataclasses
import difflib
import json
import math
import types
import typing
from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from d2gslam_warp.errors import InputError


def doc(help_text: str, default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field with a default and its documentation."""
    if isinstance(default, (list, dict)):
        raise TypeError("use default_factory for mutable defaults")
    return field(default=default, metadata={"help": help_text}, **kwargs)


@dataclass
class DataConfig:
    """How the input folder is read."""

    format: Literal["tum", "bonn"] = doc(
        "Folder layout and ground-truth convention: 'tum' (TUM RGB-D, also the synthetic "
        "generator's output) or 'bonn' (Bonn RGB-D Dynamic: its camera and ground-truth correction).", "tum")
    depth_scale: float = doc("Depth image units per metre (5000 for TUM and Bonn).", 5000.0)
    max_dt: float = doc("Largest rgb/depth/mask timestamp difference accepted when associating, seconds.", 0.02)
    gt_max_gap: float = doc("Largest gap between ground-truth samples interpolated across, seconds.", 0.1)
    stride: int = doc("Use every stride-th frame.", 1)
    max_frames: int | None = doc("Use at most this many frames after striding (null: all).", None)
    scale: float = doc("Resize factor in (0, 1] for images and intrinsics (0.5 halves the resolution).", 1.0)


@dataclass
class CameraConfig:
    """Camera intrinsics of the images on disk; leave all null to use the folder's intrinsics.json
    or the published camera of a TUM (freiburg1/2/3) or Bonn folder."""

    fx: float | None = doc("Focal length along x, pixels.", None)
    fy: float | None = doc("Focal length along y, pixels.", None)
    cx: float | None = doc("Principal point x, pixels (pixel centres at integers).", None)
    cy: float | None = doc("Principal point y, pixels.", None)
    width: int | None = doc("Image width, pixels.", None)
    height: int | None = doc("Image height, pixels.", None)
    distortion: list[float] = field(default_factory=list, metadata={
        "help": "OpenCV distortion coefficients (k1, k2, p1, p2, k3) of the images, recorded only."})


@dataclass
class TrackingConfig:
    """Camera tracking by rendering the static map (paper Sec. 3.D, first stage), then both maps (second stage)."""

    method: Literal["adam", "gauss_newton"] = doc(
        "'gauss_newton': align the frame coarse to fine to the latest keyframe's RGB-D image or to one render "
        "of the static map (photometric option), a few Levenberg-Marquardt iterations per pyramid level "
        "(tracking/dense.py); 'adam': Adam steps on the paper's loss, a full render per step (tracking/track.py), "
        "about 100 times the tracking time (README, Tracking).", "gauss_newton")
    levels: list[int] = field(default_factory=lambda: [4, 4, 4, 3, 3], metadata={
        "help": "gauss_newton: iterations per pyramid level, coarsest first (each level half the size of the next; "
                "levels narrower than min_level_width are left out, with their iterations: 4 / 3 / 3 at 160x120, "
                "all five at 640x480, where three levels left 10 cm steps of the 15-frame synthetic sequence "
                "unresolved)."})
    min_level_width: int = doc("gauss_newton: the coarsest pyramid level is at least this many pixels wide.", 32)
    sigma_color: float = doc("gauss_newton: photometric noise and Huber threshold, intensity in [0, 1].", 0.02)
    sigma_depth: float = doc("gauss_newton: point-to-plane noise and Huber threshold, metres.", 0.01)
    photometric: Literal["keyframe", "render"] = doc(
        "gauss_newton: the photometric residuals compare the frame with the latest keyframe's own colour at its "
        "tracked pose (with geometry keyframe the map is not rendered for tracking: the frame is aligned to that "
        "keyframe's RGB-D image) or with a render of the static map at the predicted pose (on the 64x48 demo that "
        "shrank the trajectory by 3.5 %: ATE 0.98 cm against 0.14 cm; README, Tracking).", "keyframe")
    geometry: Literal["keyframe", "render"] = doc(
        "gauss_newton: the point-to-plane residuals are taken against the latest keyframe's own depth (the "
        "sensor's, at its tracked pose) or against the render's expected depth (biased towards the camera while "
        "the map is young: at 64x48 after 30 mapping steps, 13 mm at the median).", "keyframe")
    max_depth_gap: float = doc("gauss_newton: a point of the frame and the surface's point it lands on are compared "
                               "only when their depths differ by at most this, metres, at the finest pyramid level "
                               "(twice that at the next coarser, and so on).", 0.1)
    damping: float = doc("gauss_newton: smallest Levenberg-Marquardt damping (a share of the diagonal).", 1.0e-4)
    polish_iterations: int = doc("gauss_newton: Adam steps on the paper's loss (lr_translation, lr_rotation; a "
                                 "render per step) after the alignment (0: none).", 0)
    prealign: bool = doc("gauss_newton: before motion separation the frame, all its pixels, is aligned to the "
                         "latest keyframe from the constant-velocity prediction (again from the previous pose when "
                         "the loss is above twice the recent median, the lower kept); separation and the first "
                         "stage start there, and a frame without a motion mask keeps it (with fast motion the "
                         "prediction alone made the static scene look like moving content).", True)
    recovery: bool = doc("A frame whose tracking failed is tracked again from poses found without the map: "
                         "frame-to-frame RGB-D odometry against the previous frame (from the constant-velocity "
                         "motion and from none) and the previous pose; the lowest loss that does not fail is kept.",
                         True)
    odometry_levels: list[int] = field(default_factory=lambda: [8, 8, 8, 6, 4], metadata={
        "help": "Recovery's frame-to-frame odometry: iterations per pyramid level, coarsest first."})
    reanchor_after: int = doc("After this many failed frames in a row the next failed frame is taken at its "
                              "odometry pose as tracked (mapped, the loss history restarted), so that a run "
                              "re-anchors instead of failing every frame after a loss (0: never).", 3)
    iterations: int = doc("adam: largest number of pose optimisation steps per frame.", 100)
    lr_rotation: float = doc("Adam learning rate of the rotation part of the pose update (radians).", 0.003)
    lr_translation: float = doc("Adam learning rate of the translation part of the pose update (metres).", 0.001)
    converged_step: float = doc("A step improves on the best loss so far when it lowers it by this relative amount.",
                                1.0e-4)
    patience: int = doc("Stop after this many steps in a row without improvement (Adam's momentum makes the loss "
                        "oscillate for several steps before it settles; 10 stopped 1 in 3 test perturbations early).",
                        20)
    max_loss_ratio: float = doc("A frame's tracking fails (the frame keeps its constant-velocity prediction, is "
                                "flagged in metrics.json and maps nothing) when its final loss exceeds this many "
                                "times the median final loss of the last 10 tracked frames (0: never).", 10.0)
    lambda_color: float = doc("Weight lambda_c^t of the colour L1 term.", 0.9)
    lambda_depth: float = doc("Weight lambda_d^t of the depth L1 term.", 0.1)
    min_alpha: float = doc("Pixels count only where the rendered alpha exceeds this.", 0.95)
    joint_iterations: int = doc("adam: largest number of pose steps of the second stage, against the static and "
                                "dynamic maps together, on frames with moving content once the dynamic map is "
                                "mature (tracking/joint.py; gauss_newton aligns to the render of both maps with "
                                "the iterations of levels); 0 switches the stage off.", 30)
    joint_min_frames: int = doc("The dynamic map is mature only after this many frames with moving content "
                                "(at most dynamic.replay_frames).", 3)
    joint_max_color_error: float = doc("Mature only if both maps predicted the moving pixels of the latest frame "
                                       "with moving content, before it was mapped, to this mean colour L1 per "
                                       "channel or better.", 0.1)
    joint_max_depth_error: float = doc("Mature only if they also predicted those pixels to this mean depth error "
                                       "or better, metres.", 0.05)


@dataclass
class BundleConfig:
    """Dense bundle adjustment of the keyframe poses (paper Sec. 3.D, third stage; tracking/dba.py)."""

    enabled: bool = doc("Adjust a window of keyframes after each new keyframe, and all of them at the end of the "
                        "run (off until measured in the full pipeline at 640x480: below 320x240 the DIS flow's "
                        "error of a few tenths of a pixel leaves more pose error than render-based tracking; "
                        "see README, Dense bundle adjustment).", False)
    window: int = doc("Keyframes in the local window: the new one and the ones before it; the oldest is held "
                      "fixed.", 6)
    long_edges: int = doc("Older keyframes outside the window joined to the new one, held fixed, when their "
                          "views overlap (at most this many, the most recent first).", 2)
    min_overlap: float = doc("Two keyframes are joined when at least this share of the sampled pixels of one, "
                             "moved by the current poses, lands inside the other with depth in front, and at "
                             "least this share of the samples passes the flow checks.", 0.3)
    stride: int = doc("Correspondences are sampled one pixel in this many each way at 640x480 (scaled with the "
                      "image size, at least 1); DROID-SLAM works at 1/8.", 8)
    iterations: int = doc("Levenberg-Marquardt iterations of the local window.", 4)
    final_iterations: int = doc("Levenberg-Marquardt iterations of the final pass over all keyframes, the first "
                                "held fixed (0: none).", 10)
    robust_scale: float = doc("Cauchy scale of the reprojection residual, pixels at 640x480 (scaled with the "
                              "image size).", 2.0)
    max_fb_error: float = doc("Correspondences whose forward and backward flows disagree by more than this are "
                              "dropped, pixels at 640x480 (scaled).", 1.0)
    fb_scale: float = doc("Confidence 1 / (1 + (e / fb_scale)^2) of a correspondence with forward-backward "
                          "error e, pixels at 640x480 (scaled).", 0.5)
    flow_preset: Literal["ultrafast", "fast", "medium"] = doc("OpenCV DIS optical-flow preset.", "medium")
    mask_margin: float = doc("Correspondences this close to moving content (in either keyframe) are dropped, "
                             "pixels at 640x480 (scaled): DIS flow bleeds from a moving object into the static "
                             "pixels around it.", 32.0)


@dataclass
class MappingConfig:
    """Incremental static 3D Gaussian mapping with keyframes (paper Sec. 3.C and Sec. 4)."""

    init_downsample: int = doc("Keep one pixel in this many when initialising from the first frame (at "
                               "640x480; scaled with the image area, at least 1).", 32)
    expand_downsample: int = doc("Keep one pixel in this many of the unobserved pixels of a new keyframe (at "
                                 "640x480; scaled with the image area, at least 1).", 128)
    iterations: int = doc("Optimisation steps after each new keyframe.", 150)
    densify_every: int = doc("Every this many of those steps (before the last), Gaussians are added at the new "
                             "keyframe's under-fit pixels and coarse Gaussians there are split (see densify_error, "
                             "split_pixels); 0: never.", 50)
    densify_error: float = doc("A static pixel with valid depth is under-fit when the render's colour differs "
                               "from the keyframe's by more than this (mean absolute error over the channels, "
                               "colours in [0, 1]).", 0.05)
    densify_downsample: int = doc("Keep one pixel in this many of the under-fit pixels (at 640x480; scaled with "
                                  "the image area, at least 1).", 4)
    split_pixels: float = doc("At each densification, a Gaussian seen by the new keyframe whose largest std-dev "
                              "spans more than this many pixels (at 640x480; scaled with the image size) and that "
                              "lies on under-fit pixels (half of the square around its centre, as wide as this) is "
                              "split in two narrower ones; 0: no splitting.", 4.0)
    window: int = doc("Earlier keyframes sampled with the new one during those steps.", 8)
    keyframe_translation: float = doc("New keyframe when the camera moved this far from the last one, metres.",
                                      0.05)
    keyframe_rotation: float = doc("New keyframe when the camera turned this much from the last one, degrees.", 5.0)
    keyframe_overlap: float = doc("New keyframe when this share of the pixels or less is covered by the map.", 0.9)
    keyframe_every: int = doc("New keyframe at the latest this many frames after the last one.", 10)
    unobserved_alpha: float = doc("Pixels with a rendered alpha below this are unobserved (expanded).", 0.5)
    new_surface_margin: float = doc(
        "Pixels whose observed depth is this much nearer than the rendered depth are new surface, metres.", 0.1)
    lambda_color: float = doc("Weight lambda_c of the colour term.", 0.9)
    lambda_depth: float = doc("Weight lambda_d of the depth L1 term.", 0.1)
    ssim_weight: float = doc("Weight of (1 - SSIM) in the colour term, the rest is L1.", 0.2)
    lr_means: float = doc(
        "Adam learning rate of the means, metres. The paper's 1.6e-6 leaves the means where they were "
        "initialised, and isotropic Gaussians on slanted surfaces then render depth biased towards the "
        "camera (see configs/README.md).", 5.0e-4)
    lr_scales: float = doc("Adam learning rate of the log-scales.", 1.0e-3)
    lr_rotation: float = doc("Adam learning rate of the quaternions.", 1.0e-3)
    lr_opacity: float = doc("Adam learning rate of the opacity logits.", 0.05)
    lr_color: float = doc("Adam learning rate of the colours.", 2.5e-3)
    prune_opacity: float = doc("Gaussians whose opacity falls below this are removed.", 0.005)
    prune_scale: float = doc("Gaussians whose largest std-dev exceeds this are removed, metres.", 0.5)
    cuda_graphs: bool = doc("Replay the optimisation steps after each keyframe as CUDA graphs (captured after "
                            "two eager steps, again after densification or a grown pair buffer). CUDA only: on "
                            "the CPU the steps run as they are.", False)
    initial_opacity: float = doc("Opacity of a new Gaussian.", 0.5)
    max_gaussians: int = doc("Largest map size: a keyframe adds at most the room left, a random subset of its "
                             "new pixels.", 500000)


@dataclass
class SeparationConfig:
    """Geometric-prompt dynamic separation (paper Sec. 3.B) with the weight-free refiner."""

    enabled: bool = doc("Detect moving content and keep it out of tracking, static mapping and map expansion.",
                        True)
    geometric_threshold: float = doc("|R_g| above this counts as inconsistent, metres; also the margin by which a "
                                     "later keyframe must see past an earlier keyframe's surface for it to count "
                                     "as gone.", 0.2)
    min_area: float = doc("sigma_d: a frame holds moving content when an inconsistent region is larger "
                          "than this many pixels (at 640x480; scaled with the image area).", 400.0)
    coarse_threshold: float = doc("tau_d: R_p (static map's depth minus the frame's) above this marks coarse "
                                  "dynamic regions, metres.", 0.5)
    min_alpha: float = doc("R_p only where the static map renders alpha above this.", 0.5)
    front_margin: float = doc("Motion evidence: a pixel nearer than the static map's render (where the map covers it) "
                              "by more than this, metres.", 0.05)
    agree_margin: float = doc("Motion evidence: a pixel the static map covers speaks against motion only where its "
                              "depth is within this of the map's render (anywhere within reach), metres; off it "
                              "by more, and not in front of it by more than front_margin, it shows neither way (the "
                              "foot of a mover's face, a few centimetres in front of what stands behind it; a map a "
                              "few centimetres off).", 0.025)
    reach: float = doc("Motion evidence: how far a static surface may lie misregistered (pose or render error, "
                       "the sensor's mixed pixels along depth edges) and still count as where it is, pixels at "
                       "640x480 (scaled with the image size, at least 1): the comparisons with the map's render and "
                       "with earlier frames take the nearest (or farthest, or any agreeing) depth within this many "
                       "pixels, and evidence counts only in square blocks twice as wide plus one, so strips up to "
                       "twice this thin drop out (the background a mover uncovers is judged within one pixel at "
                       "every size).", 4.0)
    depth_step: float = doc("The refiner steps between neighbours whose depths differ by at most this "
                            "share of the nearer one (within objects and surfaces).", 0.05)
    hold_frames: int = doc("For this many frames after the detector last fired, coarse regions touching the "
                           "previous frame's mask are prompts even when the detector is quiet (a slow mover "
                           "can shift too little between two frames to be detected).", 10)
    evidence_share: float = doc("A surface carries motion evidence when at least this share of its pixels that show "
                                "whether they moved (agreeing with the static map's render within agree_margin and "
                                "not on a gone surface, or with evidence) have it: nearer than the map's render by "
                                "more than front_margin, or than the previous or reference frame saw along the ray by "
                                "more than geometric_threshold. "
                                "A prompt grows only over such surfaces and pixels; every segmenter's mask regions "
                                "must pass the same test.", 0.4)
    ghost_share: float = doc("A surface of the reference frame has gone (a mover, which the static map may still hold "
                             "where it was) when the frame sees past at least this share of it by more than "
                             "geometric_threshold; where the frame lands on it, agreeing with the map is no sign of "
                             "being static.", 0.1)
    surface_angle: float = doc("Neighbouring pixels lie on one surface only when their normals are within this angle, "
                               "degrees (an object meets the floor it stands on at a crease).", 30.0)
    surface_offset: float = doc("Neighbouring pixels lie on one surface only when each is within this share of its "
                                "depth of the other's tangent plane (a board on a wall is a step in front of it).",
                                0.01)
    baseline_frames: int = doc("Motion evidence also comes from a reference frame between this many and twice this "
                               "many frames back (the first frame, before that; R_g against it in the detector too), "
                               "so that a slow mover, which shifts too little between two frames, accumulates a "
                               "visible step; 0: the previous frame only.", 10)
    carry_share: float = doc("While the hold lasts, a depth-continuous segment (or a smooth surface larger than "
                             "carry_area) of which at least this share is covered by the previous frame's mask, "
                             "carried into the frame through the relative pose, stays masked (a slow mover the map "
                             "has absorbed), for at most hold_frames frames without evidence of its own; > 1 switches "
                             "carrying off.", 0.5)
    carry_area: float = doc("While the hold lasts, a smooth surface (as the refiner cuts them) larger than this many "
                            "pixels (at 640x480; scaled with the image area) of which at least carry_share is covered "
                            "by the carried mask stays masked too, though its depth-continuous segment is not (a box "
                            "sliding on a table is one such segment with the table); smaller surfaces are not "
                            "carried by themselves (the fragments of real clutter beside a mover).", 1600.0)
    confirm_frames: int = doc("A masked pixel is carried forward (carry) or back (revision) only once the mask has had "
                              "evidence of its own there in at least this many frames, counted along the carried "
                              "mask: a false detection that lasts one frame (a depth edge misregistered by a pixel) "
                              "then stays in its frame; 1 carries everything.", 2)
    recheck: bool = doc("After tracking a frame whose mask holds anything, compute the mask again at the tracked "
                        "pose; that mask is the one mapped with, carried on and written (tracking uses the one "
                        "at the predicted pose).", True)
    dilation: int = doc("Tracking and the static map also leave out the pixels this close to the motion mask "
                        "(pixels at 640x480; scaled with the image width): a margin for the mixed pixels, in "
                        "depth and colour, along a mover's outline. The mask itself (written, scored, mapped "
                        "into the dynamic map) is not grown.", 1)
    open_radius: int = doc("The motion mask is opened (eroded, then grown back) by a square of this radius "
                           "(pixels at 640x480; scaled with the image size, 0 below about 320x240): lines "
                           "narrower than the square, which depth discontinuities leave, are not movers. 0: off.",
                           2)
    segmenter: Literal["geometric", "yolox_selfie", "yolo_world_sam"] = doc(
        "Turns prompts into object masks: 'geometric' (weight-free depth-continuity refiner), 'yolox_selfie' "
        "(YOLOX-nano boxes + MediaPipe selfie person masks, geometric refiner for points and other boxes) or "
        "'yolo_world_sam' (the paper's YOLO-World boxes + MobileSAM masks, ONNX files you supply).", "geometric")
    yolox_model: str = doc("yolox_selfie: YOLOX-nano COCO ONNX file (input 'images' [1,3,416,416]).", "")
    selfie_model: str = doc("yolox_selfie: MediaPipe selfie segmentation ONNX file (input 'input_1:0').", "")
    yolox_classes: list[int] = field(
        default_factory=lambda: [0, 1, 2, 3, 5, 7, 14, 15, 16, 17, 18, 19, 24, 26, 28, 32],
        metadata={"help": "yolox_selfie: COCO class ids that may move (person, bicycle, car, motorcycle, bus, "
                          "truck, bird, cat, dog, horse, sheep, cow, backpack, handbag, suitcase, sports ball)."})
    yolo_world_model: str = doc("yolo_world_sam: YOLO-World ONNX file (input 'images' [1,3,640,640]; outputs "
                                "num_dets/boxes/scores/labels or output0).", "")
    yolo_world_classes: list[int] = field(default_factory=list, metadata={
        "help": "yolo_world_sam: class ids of the export's vocabulary to use as box prompts (empty: all)."})
    sam_encoder: str = doc("yolo_world_sam: MobileSAM image encoder ONNX file (input 'input_image').", "")
    sam_decoder: str = doc("yolo_world_sam: MobileSAM mask decoder ONNX file (segment-anything export).", "")
    box_score: float = doc("Lowest detector score of a box prompt.", 0.3)


@dataclass
class DynamicConfig:
    """Dynamic mapping (paper Sec. 3.C, 3.E): moving content as 4D Gaussians."""

    enabled: bool = doc("Model the masked (moving) content with 4D Gaussians; off: it is only left out of the "
                        "static map.", True)
    knn_radius: float = doc("A static Gaussian whose mean lies within this distance of a moving point becomes "
                            "dynamic, metres (about one static Gaussian's spacing at 2 m).", 0.02)
    knn_k: int = doc("Each moving point converts at most this many of its nearest static Gaussians.", 4)
    time_sigma: float = doc("Temporal standard deviation of a new or converted 4D Gaussian, seconds.", 0.15)
    max_time_sigma: float = doc("The temporal scale of a 4D Gaussian is held at or below this, seconds: the "
                                "replay buffer constrains a Gaussian over about its own span only, and one "
                                "that grows longer-lived spreads over other times (see configs/README.md).", 0.15)
    birth_bound: bool = doc("A 4D Gaussian added for new moving content is drawn only from the time of the oldest "
                            "frame of the replay buffer it is first optimised over (its birth time): no frame "
                            "before that one constrains it. Off: it also fades in over the earlier frames, which "
                            "have left the buffer. Converted static Gaussians are drawn at every time either "
                            "way.", True)
    active_weight: float = doc("A frame's optimisation holds fixed the 4D Gaussians whose temporal weight is "
                               "below this at the time of every frame in the buffer (Adam would move them at "
                               "full step size on vanishing gradients).", 0.01)
    initial_opacity: float = doc("Peak opacity of a new 4D Gaussian.", 0.5)
    max_gaussians: int = doc("Largest number of dynamic Gaussians: a frame adds at most the room left.", 300000)
    new_downsample: int = doc("New 4D Gaussians at a random one in this many of the masked pixels the map does "
                              "not explain, each as wide as the kept pixels' spacing (1: every such pixel, as in "
                              "the paper).", 1)
    crop_margin: int = doc("The retrospective optimisation renders each frame over the bounding box of its "
                           "moving pixels grown by this many pixels (at least 16 x 16), not the whole image "
                           "(-1: the whole image).", -1)
    preserve_background: bool = doc("Outside each buffer frame's moving region (its motion mask grown by "
                                    "background_margin), the retrospective optimisation fits the render of both "
                                    "maps to the static map's own render instead of the frame: dynamic Gaussians "
                                    "that change the image there are pulled back, and none is fitted to the static "
                                    "map's errors on the background. Off: the whole frame is the target, as in the "
                                    "paper.", True)
    background_margin: int = doc("Pixels around the motion mask (at 640x480; scaled with the image size) that still "
                                 "compare with the frame under preserve_background: the mixed pixels along a "
                                 "mover's outline.", 4)
    cuda_graphs: bool = doc("Replay the retrospective optimisation's steps as CUDA graphs (one for the current "
                            "frame, one for replayed frames; captured after two eager steps of each). CUDA and "
                            "crop_margin -1 only: otherwise the steps run as they are.", False)
    replay_frames: int = doc("Dynamic replay buffer: past frames with moving content revisited by the "
                             "retrospective optimisation.", 16)
    iterations: int = doc("Retrospective optimisation steps of the dynamic Gaussians per frame with moving "
                          "content.", 100)
    retrospective: bool = doc("Sample the replay buffer's frames during those steps; off: the current frame "
                              "only.", True)
    lambda_color: float = doc("Weight lambda_c of the colour term L_c.", 0.9)
    lambda_depth: float = doc("Weight of the depth L1 term L_d (the paper's L_dynamic has none; the issue asks "
                              "for it).", 0.1)
    lambda_spatial: float = doc("Weight lambda_sp of the spatial loss L_sp on neighbouring velocities.", 0.05)
    lambda_motion: float = doc("Weight lambda_mc of the motion-consistency loss L_mc.", 0.1)
    spatial_neighbours: int = doc("M: dynamic neighbours (within knn_radius) whose mean velocity L_sp compares "
                                  "each velocity with.", 8)
    lr_means: float = doc("Adam learning rate of the spatial means.", 8.0e-4)
    lr_time: float = doc("Adam learning rate of the time centres.", 1.6e-4)
    lr_scales: float = doc("Adam learning rate of the log-scales (space and time).", 5.0e-3)
    lr_rotation: float = doc("Adam learning rate of the rotors (a velocity of v m/s takes an x-t rotor angle of "
                             "about v radians).", 1.0e-2)
    lr_opacity: float = doc("Adam learning rate of the opacity logits.", 0.05)
    lr_color: float = doc("Adam learning rate of the colours.", 2.5e-3)
    prune_opacity: float = doc("Dynamic Gaussians whose peak opacity falls below this are removed.", 0.005)


@dataclass
class RunConfig:
    """Where and how the run executes."""

    device: str = doc("Compute device: 'cpu', 'cuda' or 'cuda:N'.", "cpu")
    progress: bool = doc("Show progress lines on stderr.", True)
    seed: int = doc("Seed of every random choice (pixel subsampling, keyframe sampling).", 0)
    checkpoint_every: int = doc("Save the run's state to OUT/checkpoint every this many frames, for --resume "
                                "after an interruption (0: never); the finished run removes it.", 10)
    timings: bool = doc("Wait for the device around every timed stage, so that the per-stage times of "
                        "metrics.json are the device's work; false lets the stages overlap on a GPU (the times "
                        "are then launch times there; on the CPU they are exact either way).", True)


@dataclass
class Config:
    """The complete configuration of a run; saved resolved as OUT/config.yaml."""

    data: DataConfig = field(default_factory=DataConfig, metadata={"help": "Input reading."})
    camera: CameraConfig = field(default_factory=CameraConfig, metadata={"help": "Camera intrinsics."})
    tracking: TrackingConfig = field(default_factory=TrackingConfig, metadata={"help": "Camera tracking."})
    dba: BundleConfig = field(default_factory=BundleConfig, metadata={"help": "Dense bundle adjustment."})
    mapping: MappingConfig = field(default_factory=MappingConfig, metadata={"help": "Static mapping."})
    separation: SeparationConfig = field(default_factory=SeparationConfig,
                                         metadata={"help": "Dynamic/static separation."})
    dynamic: DynamicConfig = field(default_factory=DynamicConfig, metadata={"help": "Dynamic mapping."})
    run: RunConfig = field(default_factory=RunConfig, metadata={"help": "Execution."})


def is_section(tp: Any) -> bool:
    """True for nested config dataclasses."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def field_types(cls: type) -> dict[str, Any]:
    """Resolved annotations of a config dataclass, keyed by field name."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def parse_float(text: str, key: str) -> float:
    """A number written as text; YAML 1.1 reads exponents without a dot (``1e-4``) as strings."""
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{key}: expected a number, got {text!r}") from None


def check_value(value: Any, tp: Any, key: str) -> Any:
    """Return ``value`` converted to type ``tp`` or raise InputError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return check_value(value, option, key)
            except InputError as exc:
                errors.append(str(exc))
        raise InputError(errors[0] if errors else f"{key}: invalid value {value!r}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise InputError(f"{key}: must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{key}: expected a list, got {value!r}")
        return [check_value(v, item_tp, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            value = parse_float(value, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{key}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp} for {key}")


def build_section(cls: type, values: Any, prefix: str) -> Any:
    """Instantiate config dataclass ``cls`` from a mapping, strictly."""
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise InputError(f"{prefix.rstrip('.') or 'config'}: expected a mapping of keys, got {values!r}")
    types_ = field_types(cls)
    kwargs = {}
    for key, value in values.items():
        dotted = f"{prefix}{key}"
        if key not in types_:
            raise InputError(f"{dotted}: unknown config key{closest_key(str(dotted))}")
        tp = types_[key]
        kwargs[key] = build_section(tp, value, f"{dotted}.") if is_section(tp) else check_value(value, tp, dotted)
    return cls(**kwargs)


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of a config (for YAML)."""
    return dataclasses.asdict(config)


def closest_key(key: str) -> str:
    """"; did you mean 'a.b'?" for the known dotted key most like ``key``, or "" for none close."""
    known = [dotted for dotted, *_ in config_reference()]
    match = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    return f"; did you mean {match[0]!r}?" if match else ""


def apply_override(tree: dict[str, Any], assignment: str) -> None:
    """Apply one ``a.b=value`` override to a nested dict; the value is parsed as YAML."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"{assignment!r}: expected key=value, e.g. data.stride=2")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise InputError(f"{key}: cannot parse value {raw!r}") from None
    node = tree
    parts = key.split(".")
    cls = Config
    for depth, part in enumerate(parts):
        types_ = field_types(cls)
        dotted = ".".join(parts[: depth + 1])
        if part not in types_:
            raise InputError(f"{dotted}: unknown config key{closest_key(key)}")
        if depth == len(parts) - 1:
            if is_section(types_[part]):
                raise InputError(f"{dotted}: is a section; set one of its keys, e.g. {dotted}.<key>=value")
            node[part] = check_value(value, types_[part], dotted)
        else:
            cls = types_[part]
            if not is_section(cls):
                raise InputError(f"{dotted}: is not a section")
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(f"{dotted}: expected a mapping of keys")


def validate_optimisation(config: Config) -> None:
    """Ranges of the tracking, mapping, separation and dynamic keys."""
    rules = [
        ("tracking", ("patience", "iterations", "min_level_width"), lambda v: v >= 1, "must be >= 1"),
        ("tracking", ("levels", "odometry_levels"), lambda v: len(v) >= 1 and all(n >= 0 for n in v),
         "must list one or more iteration counts >= 0"),
        ("tracking", ("sigma_color", "sigma_depth", "max_depth_gap"), lambda v: v > 0, "must be positive"),
        ("tracking", ("damping", "reanchor_after", "polish_iterations"), lambda v: v >= 0, "must be >= 0"),
        ("tracking", ("lr_rotation", "lr_translation", "converged_step", "lambda_color", "lambda_depth",
                      "joint_iterations", "joint_max_color_error", "joint_max_depth_error"),
         lambda v: v >= 0, "must be >= 0"),
        ("tracking", ("joint_min_frames",), lambda v: 1 <= v <= config.dynamic.replay_frames,
         f"must be in [1, dynamic.replay_frames = {config.dynamic.replay_frames}]"),
        ("tracking", ("min_alpha",), lambda v: 0 <= v < 1, "must be in [0, 1)"),
        ("mapping", ("init_downsample", "expand_downsample", "densify_downsample", "keyframe_every", "max_gaussians"),
         lambda v: v >= 1, "must be >= 1"),
        ("mapping", ("iterations", "densify_every", "densify_error", "split_pixels", "window", "keyframe_translation",
                     "keyframe_rotation", "new_surface_margin",
                     "lambda_color", "lambda_depth", "lr_means", "lr_scales", "lr_rotation", "lr_opacity",
                     "lr_color", "prune_opacity"), lambda v: v >= 0, "must be >= 0"),
        ("mapping", ("keyframe_overlap", "unobserved_alpha", "ssim_weight"), lambda v: 0 <= v <= 1,
         "must be in [0, 1]"),
        ("mapping", ("initial_opacity",), lambda v: 0 < v < 1, "must be in (0, 1)"),
        ("mapping", ("prune_scale",), lambda v: v > 0, "must be positive"),
        ("separation", ("geometric_threshold", "min_area", "coarse_threshold", "front_margin",
                        "agree_margin", "dilation", "open_radius", "carry_area"),
         lambda v: v >= 0, "must be >= 0"),
        ("separation", ("min_alpha",), lambda v: 0 <= v < 1, "must be in [0, 1)"),
        ("separation", ("hold_frames", "baseline_frames"), lambda v: v >= 0, "must be >= 0"),
        ("separation", ("confirm_frames",), lambda v: 1 <= v <= 254, "must be in [1, 254]"),
        ("separation", ("box_score",), lambda v: 0 <= v <= 1, "must be in [0, 1]"),
        ("separation", ("reach",), lambda v: 0 <= v <= 32, "must be in [0, 32]"),
        ("separation", ("evidence_share", "ghost_share"), lambda v: 0 < v <= 1, "must be in (0, 1]"),
        ("separation", ("surface_angle",), lambda v: 0 < v <= 180, "must be in (0, 180]"),
        ("separation", ("surface_offset",), lambda v: v > 0, "must be positive"),
        ("separation", ("carry_share",), lambda v: v > 0, "must be positive"),
        ("separation", ("depth_step",), lambda v: v > 0, "must be positive"),
        ("dynamic", ("knn_radius", "time_sigma", "max_time_sigma"), lambda v: v > 0, "must be positive"),
        ("dynamic", ("active_weight",), lambda v: 0 <= v < 1, "must be in [0, 1)"),
        ("dynamic", ("knn_k", "spatial_neighbours"), lambda v: 1 <= v <= 32, "must be in [1, 32]"),
        ("dynamic", ("max_gaussians", "replay_frames", "new_downsample"), lambda v: v >= 1, "must be >= 1"),
        ("dynamic", ("crop_margin",), lambda v: v >= -1, "must be >= 0, or -1 (the whole image)"),
        ("dynamic", ("background_margin",), lambda v: v >= 0, "must be >= 0"),
        ("dynamic", ("iterations", "lambda_color", "lambda_depth", "lambda_spatial", "lambda_motion", "lr_means",
                     "lr_time", "lr_scales", "lr_rotation", "lr_opacity", "lr_color", "prune_opacity"),
         lambda v: v >= 0, "must be >= 0"),
        ("dynamic", ("initial_opacity",), lambda v: 0 < v < 1, "must be in (0, 1)"),
        ("dba", ("window",), lambda v: v >= 2, "must be >= 2"),
        ("dba", ("stride",), lambda v: v >= 1, "must be >= 1"),
        ("dba", ("long_edges", "iterations", "final_iterations"), lambda v: v >= 0, "must be >= 0"),
        ("dba", ("robust_scale", "max_fb_error", "fb_scale"), lambda v: v > 0, "must be positive"),
        ("dba", ("mask_margin",), lambda v: v >= 0, "must be >= 0"),
        ("run", ("checkpoint_every",), lambda v: v >= 0, "must be >= 0"),
        ("tracking", ("max_loss_ratio",), lambda v: v == 0 or v > 1, "must be 0 (off) or > 1"),
        ("dba", ("min_overlap",), lambda v: 0 <= v <= 1, "must be in [0, 1]"),
    ]
    for section, keys, ok, rule in rules:
        values = getattr(config, section)
        for key in keys:
            if not ok(getattr(values, key)):
                raise InputError(f"{section}.{key}: {rule}, got {getattr(values, key)}")


def validate(config: Config) -> Config:
    """Check value ranges and cross-field rules; raise InputError naming the key."""
    d = config.data
    if d.stride < 1:
        raise InputError(f"data.stride: must be >= 1, got {d.stride}")
    if d.max_frames is not None and d.max_frames < 1:
        raise InputError(f"data.max_frames: must be >= 1 or null, got {d.max_frames}")
    if not 0.0 < d.scale <= 1.0:
        raise InputError(f"data.scale: must be in (0, 1], got {d.scale}")
    for key in ("depth_scale", "max_dt", "gt_max_gap"):
        if not getattr(d, key) > 0:
            raise InputError(f"data.{key}: must be positive, got {getattr(d, key)}")
    cam = config.camera
    pinhole = {k: getattr(cam, k) for k in ("fx", "fy", "cx", "cy", "width", "height")}
    given = [k for k, v in pinhole.items() if v is not None]
    if given and len(given) < len(pinhole):
        missing = [k for k, v in pinhole.items() if v is None]
        raise InputError(f"camera.{missing[0]}: must be set together with camera.{given[0]} "
                         f"(set all of fx, fy, cx, cy, width, height or none)")
    for key in ("fx", "fy", "width", "height"):
        if pinhole[key] is not None and not pinhole[key] > 0:
            raise InputError(f"camera.{key}: must be positive, got {pinhole[key]}")
    validate_optimisation(config)
    if config.tracking.photometric == "keyframe" and config.tracking.geometry != "keyframe":
        raise InputError("tracking.photometric: keyframe needs tracking.geometry keyframe, got geometry "
                         f"{config.tracking.geometry!r}")
    device = config.run.device
    if not (device in ("cpu", "cuda") or (device.startswith("cuda:") and device[5:].isdigit())):
        raise InputError(f"run.device: must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    return config


class DuplicateKeyError(yaml.YAMLError):
    """A mapping that names one key twice (``line``: 1-based line of the second)."""

    def __init__(self, message: str, line: int):
        super().__init__(message)
        self.line = line


class UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a mapping that names a key twice (PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            if not isinstance(key, Hashable):
                continue  # the safe loader refuses it with its own message
            if key in seen:
                raise DuplicateKeyError(f"duplicate key {key!r} (first at line {seen[key]})", line)
            seen[key] = line
        return super().construct_mapping(node, deep)


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> Config:
    """Load a config file (None: the defaults), apply ``key=value`` overrides, validate.

    Raises:
        InputError: unreadable file, invalid YAML, unknown key, wrong type or out-of-range value;
            messages name the file and the dotted key.
    """
    tree: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise InputError(f"{path}: config file not found")
        try:
            loaded = yaml.load(path.read_text(encoding="utf-8"), Loader=UniqueKeyLoader)
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
        except DuplicateKeyError as exc:
            raise InputError(f"{path}:{exc.line}: {exc}") from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f":{mark.line + 1}" if mark is not None else ""
            raise InputError(f"{path}{where}: invalid YAML") from None
        if loaded is not None and not isinstance(loaded, dict):
            raise InputError(f"{path}: expected a mapping of sections at the top level")
        tree = loaded or {}
    try:
        config = build_section(Config, tree, "")
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    tree = config_to_dict(config)
    for assignment in overrides:
        try:
            apply_override(tree, assignment)
        except InputError as exc:
            raise InputError(f"--set {exc}") from None
    return validate(build_section(Config, tree, ""))


def dump_config(config: Config) -> str:
    """YAML text of a config, keys in declaration order."""
    return yaml.safe_dump(config_to_dict(config), sort_keys=False)


def config_reference() -> list[tuple[str, str, str, str]]:
    """(dotted key, type, default, help) of every config key, in declaration order."""
    rows = []

    def walk(cls: type, prefix: str) -> None:
        types_ = field_types(cls)
        for f in dataclasses.fields(cls):
            tp = types_[f.name]
            if is_section(tp):
                walk(tp, f"{prefix}{f.name}.")
                continue
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            rows.append((f"{prefix}{f.name}", type_name(tp), json.dumps(default), f.metadata["help"]))

    walk(Config, "")
    return rows


def type_name(tp: Any) -> str:
    """Readable name of a config field type."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(c) for c in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join("null" if a is type(None) else type_name(a) for a in typing.get_args(tp))
    if origin is list:
        return f"list[{type_name(typing.get_args(tp)[0])}]"
    return tp.__name__

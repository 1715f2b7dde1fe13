"""Smooth surfaces on an exact planar scene: normals against the planes' own, objects apart from their supports."""

import pytest
import torch
from conftest import DEVICES
from planar_scene import K, pitched_scene, planar_scene

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.separation.refine import depth_segments
from d2gslam_warp.separation.surfaces import back_project, surface_normals, surface_segments


def test_normals_are_the_planes_normals():
    """The wall's normal is the z axis and the floor's the y axis (up to sign), on the border too
    (one-sided differences); the pixels where wall and floor meet take one of the two, and a pixel
    with no depth-continuous neighbour along an axis (the far floor, receding by more than the
    5 % depth step per row at a grazing angle) has none."""
    depth, _ = planar_scene(())
    normals = surface_normals(depth, back_project(depth, K), 0.05)
    wall = (depth == 3.0) & torch.roll(depth == 3.0, -1, 0)
    wall[-1] = False
    assert wall.sum() > 2000
    assert torch.allclose(normals[wall][:, 2].abs(), torch.ones(int(wall.sum())), atol=1e-5)
    floor = (depth < 3.0) & torch.roll(depth < 3.0, 1, 0)
    has = floor & (normals.abs().sum(-1) > 0)
    assert has.sum() > 300
    assert torch.allclose(normals[has][:, 1].abs(), torch.ones(int(has.sum())), atol=1e-4)
    assert (floor & ~has).sum() > 50
    lone = torch.zeros(5, 5)
    lone[2, 2] = 1.0
    assert not surface_normals(lone, back_project(lone, K), 0.05).any()


@pytest.mark.parametrize("device", DEVICES)
def test_objects_are_surfaces_apart_from_their_supports(device):
    """Depth alone joins the box with the floor it stands on and the board with the wall it sits
    0.1 m in front of (3 %, under the 5 % depth step); the surfaces split both at the crease and
    at the parallel step. Each object's inner pixels (all four neighbours on it) lie in one surface
    that holds nothing else."""
    depth, masks = planar_scene()
    depth = depth.to(device)
    cfg = SeparationConfig()
    plain = depth_segments(depth, cfg.depth_step).labels.cpu()
    surfaces = surface_segments(depth, K, cfg).labels.cpu()
    everything = torch.stack(list(masks.values())).any(0)
    for name in ("box", "board"):
        assert plain[masks[name]].unique().numel() == 1
        assert (plain == plain[masks[name]][0]).logical_and(~everything).any(), f"{name} joins its support by depth"
    for name, mask in masks.items():
        inner = mask & mask.roll(1, 0) & mask.roll(-1, 0) & mask.roll(1, 1) & mask.roll(-1, 1)
        assert inner.sum() > 20, name
        labels = surfaces[inner].unique()
        assert labels.numel() == 1, name
        assert not ((surfaces == labels[0]) & ~mask).any(), f"{name}'s surface reaches past it"


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("pitch", [10.0, 30.0])
def test_a_face_standing_on_the_floor_seen_from_above_is_its_own_surface(device, pitch):
    """A camera pitched down sees a vertical face standing on the floor; depth runs on from the
    face into the floor. Central differences give the pixels on the crease a blend of both
    normals, within the angle of each face in two steps, and at these pitches joined the face to
    the floor; the one-sided differences along the flatter side keep them apart: the face's inner
    pixels lie in one surface that holds nothing else, and the floor's surface holds none of the
    face."""
    depth, face = pitched_scene(pitch)
    depth, face = depth.to(device), face.to(device)
    surfaces = surface_segments(depth, K, SeparationConfig()).labels
    inner = face & face.roll(1, 0) & face.roll(-1, 0) & face.roll(1, 1) & face.roll(-1, 1)
    assert inner.sum() > 100
    labels = surfaces[inner].unique()
    assert labels.numel() == 1
    assert not ((surfaces == labels[0]) & ~face).any()
    floor = surfaces[-1, 40]
    assert not ((surfaces == floor) & face).any()

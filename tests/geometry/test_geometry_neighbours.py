"""Hash-grid radius k-nearest neighbours against brute force (all pairwise distances in float64)."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.geometry.neighbours import radius_neighbours


def brute_force(queries: torch.Tensor, points: torch.Tensor, radius: float, k: int, exclude_self: bool = False):
    """Sorted squared distances of the k nearest points within radius ([Q, k], inf-padded) and counts."""
    d2 = torch.cdist(queries.double(), points.double()) ** 2
    if exclude_self:
        d2.fill_diagonal_(float("inf"))
    d2 = torch.where(d2 <= radius * radius, d2, torch.full_like(d2, float("inf")))
    near = d2.sort(dim=1).values[:, :k]
    if near.shape[1] < k:
        near = torch.cat([near, near.new_full((near.shape[0], k - near.shape[1]), float("inf"))], dim=1)
    return near, torch.isfinite(near).sum(dim=1)


def check_against_brute_force(queries, points, radius, k, exclude_self=False):
    nb = radius_neighbours(queries, points, radius, k, exclude_self=exclude_self)
    ref_d2, ref_count = brute_force(queries.cpu(), points.cpu(), radius, k, exclude_self)
    index, dist2, count = nb.index.cpu(), nb.dist2.cpu(), nb.count.cpu()
    assert torch.equal(count, ref_count)
    finite = torch.isfinite(ref_d2)
    assert torch.equal(torch.isfinite(dist2), finite)
    assert torch.allclose(dist2[finite].double(), ref_d2[finite], rtol=1e-5, atol=1e-9)
    assert torch.equal(index >= 0, finite)
    # every returned index is a real point at the distance reported (ties may pick either point)
    rows = torch.arange(queries.shape[0])[:, None].expand_as(index)
    true_d2 = ((queries.cpu()[rows[finite]].double() - points.cpu()[index[finite]].double()) ** 2).sum(-1)
    assert torch.allclose(true_d2, dist2[finite].double(), rtol=1e-5, atol=1e-9)
    if exclude_self:
        assert not (index == torch.arange(queries.shape[0])[:, None]).any()
    # each row lists distinct points
    for r in range(index.shape[0]):
        row = index[r][index[r] >= 0]
        assert row.unique().numel() == row.numel()
    return nb


@pytest.mark.parametrize("device", DEVICES)
def test_random_points_match_brute_force(device):
    g = torch.Generator().manual_seed(0)
    points = torch.rand(3000, 3, generator=g).to(device)
    queries = (torch.rand(700, 3, generator=g) * 1.2 - 0.1).to(device)  # some outside the points' box
    nb = check_against_brute_force(queries, points, radius=0.08, k=8)
    assert 0 < int((nb.count == 8).sum()) < 700  # both full and partial rows are exercised


@pytest.mark.parametrize("device", DEVICES)
def test_points_as_their_own_queries(device):
    g = torch.Generator().manual_seed(1)
    points = (torch.randn(1500, 3, generator=g) * 0.2).to(device)
    check_against_brute_force(points, points, radius=0.05, k=6, exclude_self=True)


@pytest.mark.parametrize("device", DEVICES)
def test_far_points_sharing_hash_buckets_are_not_neighbours(device):
    """Points spread over 200 m with a 2 cm radius: the 128^3 table folds many far cells into one
    bucket, so most candidates are far away and must be rejected by the distance test."""
    g = torch.Generator().manual_seed(2)
    points = (torch.rand(4000, 3, generator=g) * 200.0 - 100.0).to(device)
    queries = torch.cat([points[:300] + 0.005, (torch.rand(300, 3, generator=g) * 200.0 - 100.0).to(device)])
    check_against_brute_force(queries, points, radius=0.02, k=4)


@pytest.mark.parametrize("device", DEVICES)
def test_duplicates_and_ties(device):
    """Clustered duplicates: every point of a cluster is at distance 0 from the others."""
    base = torch.tensor([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.5, 2.0]])
    points = base.repeat_interleave(5, dim=0).to(device)
    check_against_brute_force(points, points, radius=0.1, k=3, exclude_self=True)
    check_against_brute_force(base.to(device), points, radius=0.6, k=12)


@pytest.mark.parametrize("device", DEVICES)
def test_empty_inputs(device):
    points = torch.rand(10, 3, device=device)
    none = torch.zeros(0, 3, device=device)
    nb = radius_neighbours(points, none, 0.1, 4)
    assert nb.index.shape == (10, 4) and (nb.index == -1).all() and torch.isinf(nb.dist2).all()
    assert not nb.found.any()
    assert radius_neighbours(none, points, 0.1, 4).index.shape == (0, 4)


def test_bad_arguments_are_named():
    p = torch.rand(5, 3)
    with pytest.raises(ValueError, match="points"):
        radius_neighbours(p, torch.rand(5, 2), 0.1, 2)
    with pytest.raises(ValueError, match="queries"):
        radius_neighbours(p.double(), p, 0.1, 2)
    with pytest.raises(ValueError, match="radius"):
        radius_neighbours(p, p, 0.0, 2)
    with pytest.raises(ValueError, match="k"):
        radius_neighbours(p, p, 0.1, 33)
    with pytest.raises(ValueError, match="exclude_self"):
        radius_neighbours(p[:3], p, 0.1, 2, exclude_self=True)

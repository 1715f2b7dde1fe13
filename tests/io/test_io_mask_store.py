"""The run's mask store: masks settle to disk once revision cannot reach them and are handed back
in order; the tally's scores match numpy; a resumed store comes from its state_dict."""

import cv2
import numpy as np
import pytest

from d2gslam_warp.io.mask_store import STAGING, MaskStore
from d2gslam_warp.run_summary import MaskTally


def random_masks(frames: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    rng = np.random.default_rng(seed)
    masks = [rng.random((6, 8)) < 0.3 for _ in range(frames)]
    truths = [rng.random((6, 8)) < 0.3 if k % 3 else None for k in range(frames)]
    return masks, truths


def test_only_the_revision_window_stays_in_memory_and_the_rest_is_on_disk(tmp_path):
    timestamps = 100.0 + np.arange(7) / 30.0
    store = MaskStore(tmp_path, timestamps, pending=2)
    masks, truths = random_masks(7, 0)
    for k in range(7):
        settled = store.add(k, masks[k], truths[k])
        assert sorted(store.recent) == list(range(max(0, k - 1), k + 1))
        assert [s.index for s in settled] == ([k - 2] if k >= 2 else [])
        assert all(np.array_equal(s.mask, masks[s.index]) and s.truth is truths[s.index] for s in settled)
    written = sorted(p.name for p in (tmp_path / STAGING).iterdir())
    assert written == [f"{t:.6f}.png" for t in timestamps[:5]]
    png = cv2.imread(str(tmp_path / STAGING / written[2]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint8 and np.array_equal(png, np.where(masks[2], 255, 0))


def test_revision_replaces_a_pending_mask_and_refuses_a_settled_one(tmp_path):
    store = MaskStore(tmp_path, np.arange(5, dtype=np.float64), pending=2)
    masks, truths = random_masks(5, 1)
    for k in range(5):
        store.add(k, masks[k], truths[k])
    revised = ~masks[3]
    store.revise(3, revised)
    with pytest.raises(ValueError, match="frame 2"):
        store.revise(2, masks[2])
    assert [s.index for s in store.finish()] == [3, 4]
    folder = tmp_path / "masks"
    assert folder.is_dir() and not (tmp_path / STAGING).exists()
    assert np.array_equal(store.read(3), revised) and np.array_equal(store.read(4), masks[4])
    assert len(list(folder.iterdir())) == 5


def test_scores_and_motion_counts_match_numpy_over_the_final_masks(tmp_path):
    store, tally = MaskStore(tmp_path, np.arange(9, dtype=np.float64), pending=3), MaskTally()
    masks, truths = random_masks(9, 2)
    masks[4][:] = False
    truths[5] = np.zeros((6, 8), dtype=bool)  # a truth without a visible mover is not scored
    for k in range(9):
        tally.add(store.add(k, masks[k], truths[k]))
    masks[8] = masks[8] | masks[7]
    store.revise(8, masks[8])
    tally.add(store.finish())
    scored = [k for k in range(9) if truths[k] is not None and truths[k].any()]
    assert len(tally.scores) == len(scored)
    for score, k in zip(tally.scores, scored):
        m, t = masks[k], truths[k]
        assert score["iou"] == pytest.approx(np.logical_and(m, t).sum() / np.logical_or(m, t).sum())
        assert score["recall"] == pytest.approx(np.logical_and(m, t).sum() / t.sum())
    assert tally.frames_with_motion == sum(bool(m.any()) for m in masks)


def test_a_resumed_store_keeps_the_masks_an_earlier_attempt_moved_and_rewrites_its_own(tmp_path):
    """An attempt reaches the end and moves its masks, then fails before its last files; the run
    resumes from a checkpoint taken after frame 3: the masks of frames 0-1 (settled before the
    checkpoint) stay, those of frames 2-5 are this attempt's."""
    masks, truths = random_masks(6, 3)
    store = MaskStore(tmp_path, np.arange(6, dtype=np.float64), pending=2)
    for k in range(4):
        store.add(k, masks[k], truths[k])
    saved = store.state_dict()
    for k in range(4, 6):
        store.add(k, masks[k], truths[k])
    store.finish()
    again = [~m for m in masks]
    checkpoint = MaskStore(tmp_path, np.arange(6, dtype=np.float64), pending=2)
    checkpoint.load_state_dict(saved)
    for k in range(4, 6):
        checkpoint.add(k, again[k], truths[k])
    checkpoint.revise(4, again[4])
    checkpoint.recent[2] = (again[2], None)
    checkpoint.recent[3] = (again[3], None)
    checkpoint.finish()
    assert sorted(p.name for p in (tmp_path / "masks").iterdir()) == [f"{k:.6f}.png" for k in range(6)]
    for k in range(6):
        assert np.array_equal(checkpoint.read(k), masks[k] if k < 2 else again[k]), k

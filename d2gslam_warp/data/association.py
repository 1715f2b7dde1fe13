"""Matching two lists of timestamps (rgb to depth, estimate to ground truth)."""

import numpy as np


def associate_timestamps(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-timestamp matching within ``max_dt``.

    Candidate pairs are all (i, j) with ``|t_a[i] - t_b[j]| <= max_dt``; they are accepted in order
    of increasing time difference (ties: smaller i, then smaller j), each index used at most once.
    This is the rule of the TUM benchmark's ``associate.py``.

    Args:
        t_a: [N] float64 seconds.
        t_b: [M] float64 seconds.
        max_dt: largest accepted difference in seconds (>= 0).

    Returns:
        ``(idx_a, idx_b)``: [K] int64 indices of the matched pairs, sorted by ``idx_a``.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order_b = np.argsort(t_b, kind="stable")
    sorted_b = t_b[order_b]
    # Only pairs within max_dt can match: walk each a over its window of b in sorted order.
    lo = np.searchsorted(sorted_b, t_a - max_dt, side="left")
    hi = np.searchsorted(sorted_b, t_a + max_dt, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(len(t_a)), counts)
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    jb = order_b[np.repeat(lo, counts) + offsets]
    dt = np.abs(t_a[ia] - t_b[jb])
    keep = dt <= max_dt
    ia, jb, dt = ia[keep], jb[keep], dt[keep]
    order = np.lexsort((jb, ia, dt))
    used_a = np.zeros(len(t_a), bool)
    used_b = np.zeros(len(t_b), bool)
    out_a, out_b = [], []
    for k in order:
        i, j = ia[k], jb[k]
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            out_a.append(i)
            out_b.append(j)
    out_a = np.asarray(out_a, np.int64)
    out_b = np.asarray(out_b, np.int64)
    s = np.argsort(out_a, kind="stable")
    return out_a[s], out_b[s]

"""The overlap check of a map too large for an ``n x n`` array of pairs: a grid of cells.

Two areas overlap when ``|dx| < r_i + r_j - tol`` and ``|dy| < r_i + r_j -
tol`` (:mod:`.validation`). :func:`first_overlap` finds, per map, the same
first pair ``(i, j)``, ``i < j``, as that check on every pair, with memory
linear in ``n``:

- area ``i`` sits at level ``L_i``, the finest whose cells (side ``h =
  2**-L``) are at least as wide as the area, in cell ``floor(c / h)``;
- two overlapping areas are closer than the larger's side on both axes, so
  the smaller one finds the larger among the 3 x 3 cells around its centre at
  the larger one's level; each area looks up every level as coarse as its own;
- areas with ``2 r <= tol`` overlap no area of that size, so they only look up;
- on a valid map a cell of a level whose cells are at least ``8 tol`` wide
  holds at most 9 areas (they are disjoint and at least half as wide as the
  cell); a cell that holds more proves an overlap among its first 10 areas,
  whose last index bounds the answer's ``i``, so that beyond it only pairs
  with a smaller area need testing.

The time is ``O(n log n)`` per level used, unless many areas pile up within
``8 tol`` of each other.
"""

from __future__ import annotations

import numpy as np

_MAX_LEVEL = 30  # cells of 2**-30: the cell keys fit in int64
_SHIFT = 1 << 12  # more than 1 + 1e-6 * 2**_MAX_LEVEL
_QUERIES = 1 << 18  # areas looked up at once
_PAIRS = 1 << 22  # candidate pairs tested at once
_PER_CELL = 9  # areas per cell of a valid map, at the levels that bound it
_OFFSETS = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], np.int64)


def levels(half_sizes: np.ndarray) -> np.ndarray:
    """(n,) int64 grid level of each area: the finest ``L`` with ``2**-L`` at
    least its side, with a margin for rounding (at most ``_MAX_LEVEL``)."""
    side = 2.0 * half_sizes * (1.0 + 1e-9) + 1e-15
    level = np.floor(-np.log2(side)).astype(np.int64)
    level -= np.ldexp(1.0, -level) < side  # log2 rounded up
    return np.minimum(level, _MAX_LEVEL)


def _keys(points: np.ndarray, level: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell coordinates (x, y) of points in ``[-1e-6, 1 + 1e-6]``, shifted to be
    positive (even for a neighbour's) at every level up to ``_MAX_LEVEL``."""
    cell = np.floor(np.ldexp(points, level)).astype(np.int64) + _SHIFT
    return cell[:, 0], cell[:, 1]


def first_overlap(centers: np.ndarray, half_sizes: np.ndarray, tol: float) -> tuple[int, int] | None:
    """The first overlapping pair ``(i, j)``, ``i < j``, of one map (float64
    ``centers (n, 2)``, ``half_sizes (n,)``, inside the unit square), or None."""
    n = half_sizes.shape[0]
    level = levels(half_sizes)
    sized = 2.0 * half_sizes > tol
    buckets = {}
    limit = n  # pairs whose smaller area is past this need no test
    for lev in np.unique(level[sized]).tolist():
        members = np.flatnonzero(sized & (level == lev))
        cx, cy = _keys(centers[members], lev)
        keys = (cx << 32) + cy
        order = np.argsort(keys, kind="stable")  # by cell, then by area
        keys, members = keys[order], members[order]
        buckets[lev] = keys, members
        if np.ldexp(1.0, -lev) >= 8 * tol:
            start = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
            crowded = start[np.diff(np.r_[start, keys.size]) > _PER_CELL]
            if crowded.size:
                limit = min(limit, int(members[crowded + _PER_CELL].min()))

    best = None
    for lev, (keys, members) in buckets.items():
        below = np.r_[0, np.cumsum(members <= limit)]
        asking = np.flatnonzero(level >= lev)
        for first in range(0, asking.size, _QUERIES):
            q = asking[first:first + _QUERIES]
            cx, cy = _keys(centers[q], lev)
            wanted = ((cx[:, None] + _OFFSETS[:, 0]) << 32) + cy[:, None] + _OFFSETS[:, 1]  # (Q, 9)
            lo = np.searchsorted(keys, wanted, "left")
            hi = np.searchsorted(keys, wanted, "right")
            # Members of a cell are in index order: those up to the limit come first.
            hi = np.where((q > limit)[:, None], lo + below[hi] - below[lo], hi)
            lo, counts = lo.ravel(), (hi - lo).ravel()
            ends = np.cumsum(counts)
            for at in range(0, int(ends[-1]) if ends.size else 0, _PAIRS):
                flat = np.arange(at, min(at + _PAIRS, int(ends[-1])))
                seg = np.searchsorted(ends, flat, "right")
                i = q[seg // len(_OFFSETS)]
                j = members[lo[seg] + flat - (ends[seg] - counts[seg])]
                reach = half_sizes[i] + half_sizes[j] - tol
                gap = np.abs(centers[i] - centers[j])
                hit = (i != j) & (gap[:, 0] < reach) & (gap[:, 1] < reach)
                if hit.any():
                    key = int((np.minimum(i, j)[hit] * n + np.maximum(i, j)[hit]).min())
                    best = key if best is None else min(best, key)
    return None if best is None else divmod(best, n)

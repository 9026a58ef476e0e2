"""Close pairs of disks on the host (NumPy): the neighbour search of the observables.

Not the CD solver's neighbour list (``jaxgran._contacts``, fixed capacity under
jit): this one is exact, unbounded and runs on NumPy arrays of one frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["close_pairs"]

# the half stencil of a cell list: each unordered pair of neighbouring cells once
_HALF_STENCIL = ((0, 0), (1, 0), (-1, 1), (0, 1), (1, 1))


def close_pairs(x, r, cutoff):
    """Pairs (i, j), i < j, whose surface gap |x_i - x_j| - r_i - r_j is < ``cutoff`` (m).

    x (N, 2) m, r (N,) m.  Returns two int64 arrays.  Cell list of side
    2 max(r) + cutoff, vectorised over the half 3x3 stencil.
    """
    x, r = np.asarray(x, float), np.asarray(r, float)
    n = len(x)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    side = 2 * float(r.max()) + cutoff
    c = np.floor((x - x.min(axis=0)) / side).astype(np.int64) + 1   # >= 1: neighbours never wrap
    ncol = int(c[:, 0].max()) + 2
    key = c[:, 1] * ncol + c[:, 0]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    ii, jj = [], []
    for dx, dy in _HALF_STENCIL:
        nk = key + dy * ncol + dx
        lo = np.searchsorted(skey, nk, "left")
        cnt = np.searchsorted(skey, nk, "right") - lo
        i = np.repeat(np.arange(n), cnt)
        pos = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        j = order[np.repeat(lo, cnt) + pos]
        if (dx, dy) == (0, 0):
            keep = i < j
            i, j = i[keep], j[keep]
        ii.append(i)
        jj.append(j)
    i, j = np.concatenate(ii), np.concatenate(jj)
    i, j = np.minimum(i, j), np.maximum(i, j)
    gap = np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]
    keep = gap < cutoff
    return i[keep], j[keep]

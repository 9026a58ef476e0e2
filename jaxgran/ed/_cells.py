"""A cell list on the whole (unbounded) plane, wrapped onto a fixed table.

Cell (cx, cy) covers [cx L, (cx+1) L) x [cy L, (cy+1) L), L >= the largest
diameter, so every pair that can touch sits in a 3 x 3 block of cells.  The
cells map onto a power-of-two table of doubly linked lists by wrapping:
bucket = (cx mod A) + A (cy mod B), with A spanning the initial width, so cells
share a bucket only when A or B cells apart.  The domain may be unbounded (a
pile falling without a floor) at no cost in memory; readers compare the stored
cell indices to skip particles of other cells in the same bucket.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def cell_hash(cx, cy, mask, shift):
    """Bucket of cell (cx, cy); the table has mask + 1 buckets, A = 2**shift columns."""
    ax = (1 << shift) - 1
    return ((cx & ax) | (cy << shift)) & mask


@njit(cache=True)
def cells_build(x, y, n, size):
    """Return (cx, cy, head, nxt, prv, mask, shift) for particles at x[:n], y[:n]."""
    nb = 16
    while nb < 2 * n:
        nb *= 2
    mask = nb - 1
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx[i] = int(math.floor(x[i] / size))
        cy[i] = int(math.floor(y[i] / size))
    # A: the smallest power of two holding the initial columns plus a margin
    width = cx.max() - cx.min() + 3
    shift = 0
    while (1 << shift) < width and (2 << shift) <= nb:
        shift += 1
    head = np.full(nb, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    prv = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        cell_insert(i, cx, cy, head, nxt, prv, mask, shift)
    return cx, cy, head, nxt, prv, mask, shift


@njit(cache=True, inline="always")
def cell_insert(i, cx, cy, head, nxt, prv, mask, shift):
    b = cell_hash(cx[i], cy[i], mask, shift)
    h = head[b]
    nxt[i] = h
    prv[i] = -1
    if h >= 0:
        prv[h] = i
    head[b] = i


@njit(cache=True, inline="always")
def cell_remove(i, cx, cy, head, nxt, prv, mask, shift):
    p = prv[i]
    q = nxt[i]
    if p >= 0:
        nxt[p] = q
    else:
        head[cell_hash(cx[i], cy[i], mask, shift)] = q
    if q >= 0:
        prv[q] = p

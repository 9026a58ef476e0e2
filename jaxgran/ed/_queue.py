"""Event queue: a tournament tree over the particles' next-event times.

Each particle holds exactly one event (its earliest), so the queue has N fixed
leaves and no deletions: changing a particle's time is one O(log N) walk to the
root.  Every node stores its subtree's earliest time and particle side by side
(``tt``, ``ti``), so a step up reads two adjacent entries and follows no index.
``ti[1]`` is the particle with the earliest event, ``tt[1]`` its time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def tree_build(times, n):
    """Return (tt, ti), of size 2M (M = the smallest power of 2 >= n), for times[:n]."""
    m = 1
    while m < n:
        m *= 2
    tt = np.full(2 * m, math.inf)
    ti = np.full(2 * m, n, dtype=np.int64)
    for i in range(n):
        tt[m + i] = times[i]
        ti[m + i] = i
    for node in range(m - 1, 0, -1):
        a = 2 * node if tt[2 * node] <= tt[2 * node + 1] else 2 * node + 1
        tt[node] = tt[a]
        ti[node] = ti[a]
    return tt, ti


@njit(cache=True, inline="always")
def tree_update(tt, ti, i, time):
    """Set particle i's time."""
    node = tt.shape[0] // 2 + i
    tt[node] = time
    node >>= 1
    while node >= 1:
        # the left child wins ties; a computed index, not a branch (a coin toss, so mispredicted)
        a = 2 * node + np.int64(tt[2 * node + 1] < tt[2 * node])
        ta = tt[a]
        ia = ti[a]
        if (ia == ti[node]) & (ta == tt[node]):
            return  # this subtree's winner and its time are unchanged: so are the ancestors'
        tt[node] = ta
        ti[node] = ia
        node >>= 1

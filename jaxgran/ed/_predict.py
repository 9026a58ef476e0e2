"""Event prediction: a particle's next collision, wall contact or cell crossing.

Particles are rows of ``P`` (float64, (N, 8)): x, y, vx, vy, t, r, omega, m,
each stored at its own time t (Lubachevsky's lazy update) and flying on the
parabola x + v s + g s^2 / 2 until an event touches it.

Each particle holds one event, its earliest, as (time ``ev_t``, code ``ev_p``,
partner's collision count ``ev_c``).  Codes: a partner particle (>= 0), a wall
(-1 left, -2 right, -3 bottom, -4 top), a cell crossing (-5 .. -8), none (-9).
Whenever a particle is re-predicted after its trajectory or its cell changed,
each neighbour whose event is later than the new pair time is told
(``notify``): so every stored time is <= the particle's true next event, and a
stale one (the partner's count moved on) only costs a re-prediction when it
comes up.
"""

from __future__ import annotations

import math

from numba import njit

from ._cells import cell_hash
from ._queue import tree_update
from ._roots import gap_closes, pair_closes

X, Y, VX, VY, T, R, W, M = range(8)
CROSS_XP, CROSS_XM, CROSS_YP, CROSS_YM, NONE = -5, -6, -7, -8, -9
INF = math.inf
MAX_OVERLAP = 0  # index in fstat


@njit(cache=True, error_model="numpy", inline="always")
def at(P, i, t, gx, gy):
    """(x, y, vx, vy) of particle i at time t."""
    s = t - P[i, T]
    return (P[i, X] + (P[i, VX] + 0.5 * gx * s) * s, P[i, Y] + (P[i, VY] + 0.5 * gy * s) * s,
            P[i, VX] + gx * s, P[i, VY] + gy * s)


@njit(cache=True, error_model="numpy", inline="always")
def wall_gap(w, x, y, vx, vy, r, pos, gx, gy):
    """(h, dh/dt, d2h/dt2) of the gap between a particle's surface and wall w."""
    if w == 0:
        return x - r - pos, vx, gx
    if w == 1:
        return pos - x - r, -vx, -gx
    if w == 2:
        return y - r - pos, vy, gy
    return pos - y - r, -vy, -gy


@njit(cache=True, error_model="numpy", inline="always")
def first_crossing(x, y, vx, vy, ci, cj, size, gx, gy):
    """(s, code) of the first exit from cell (ci, cj).

    A boundary just crossed may sit at a gap <= 0 by round-off; gap_closes
    counts it as touching and, the particle moving inwards, finds no exit there.
    """
    lo = ci * size
    s, code = gap_closes(x - lo, vx, gx), CROSS_XM
    s2 = gap_closes(lo + size - x, -vx, -gx)
    if s2 < s:
        s, code = s2, CROSS_XP
    lo = cj * size
    s2 = gap_closes(y - lo, vy, gy)
    if s2 < s:
        s, code = s2, CROSS_YM
    s2 = gap_closes(lo + size - y, -vy, -gy)
    if s2 < s:
        s, code = s2, CROSS_YP
    return s, code


@njit(cache=True, error_model="numpy")
def predict(i, t, notify, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
            wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat):
    """Find particle i's earliest event after time t over its 3 x 3 block; queue it.

    With ``notify`` each neighbour learns of an earlier event with i.  Arrays
    are passed one by one and the scan is written out here, and every helper
    it calls is ``inline="always"``: around a call that numba did not inline
    (one that may raise), it increments and decrements the reference count of
    every array argument, 18 atomic operations per call.  Inlining the helpers
    made each prediction 3x faster and the falling pile 1.6x; a per-cell helper
    (arrays unpacked from tuples) had made the whole run 1.7x slower.
    """
    s0 = t - P[i, T]
    x = P[i, X] + (P[i, VX] + 0.5 * gx * s0) * s0
    y = P[i, Y] + (P[i, VY] + 0.5 * gy * s0) * s0
    vx = P[i, VX] + gx * s0
    vy = P[i, VY] + gy * s0
    r = P[i, R]
    ci, cj = cx[i], cy[i]
    # The cell exit first: a tight bound makes 'earlier than best' rare below.
    best, bp = first_crossing(x, y, vx, vy, ci, cj, size, gx, gy)
    best += t
    bc = 0

    for w in range(4):
        if has_wall[w]:
            h, u, a = wall_gap(w, x, y, vx, vy, r, wall_pos[w], gx, gy)
            if -h > fstat[MAX_OVERLAP]:
                fstat[MAX_OVERLAP] = -h
            # A wall more than a cell away lies beyond a cell crossing, which
            # comes first and re-predicts.  Right after a bounce h ~ 0, u > 0,
            # and gap_closes finds the return.
            if h < size:
                tw = t + gap_closes(h, u, a)
                if tw < best:
                    best, bp = tw, -1 - w

    lp = lastp[i]
    cnt_i = count[i]
    for ddx in range(-1, 2):
        qx = ci + ddx
        for ddy in range(-1, 2):
            qy = cj + ddy
            k = head[cell_hash(qx, qy, mask, shift)]
            while k >= 0:
                # (a pair whose last collisions were with each other recedes on
                # straight relative lines: it cannot meet again)
                if k != i and cx[k] == qx and cy[k] == qy and not (lp == k and lastp[k] == i):
                    sk = t - P[k, T]
                    dx = x - (P[k, X] + (P[k, VX] + 0.5 * gx * sk) * sk)
                    dy = y - (P[k, Y] + (P[k, VY] + 0.5 * gy * sk) * sk)
                    dvx = vx - (P[k, VX] + gx * sk)
                    dvy = vy - (P[k, VY] + gy * sk)
                    sig = r + P[k, R]
                    d2 = dx * dx + dy * dy
                    if d2 < sig * sig:
                        ov = sig - math.sqrt(d2)
                        if ov > fstat[MAX_OVERLAP]:
                            fstat[MAX_OVERLAP] = ov
                    tk = t + pair_closes(dx, dy, dvx, dvy, sig)
                    if tk < best:
                        best, bp, bc = tk, k, count[k]
                    if notify and tk < ev_t[k]:
                        ev_t[k], ev_p[k], ev_c[k] = tk, i, cnt_i
                        tree_update(tt, ti, k, tk)
                k = nxt[k]

    ev_t[i], ev_p[i], ev_c[i] = best, bp, bc
    tree_update(tt, ti, i, best)

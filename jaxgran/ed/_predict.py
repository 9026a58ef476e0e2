"""Event prediction: a particle's next collision, wall contact, cell crossing or end of slip.

Particles are rows of ``P`` (float64, (N, 11)): x, y, vx, vy, t, r, ax, ay,
omega, m, alpha (what a prediction reads of a neighbour first, together), each stored at its own time t (Lubachevsky's lazy update) and
moving on the parabola x + v s + a s^2 / 2, spin omega + alpha s, until an
event touches it.  A flying particle has a = gravity, alpha = 0; one in a
resting contact with a wall (``rest``, see ``_rest``) has no normal
acceleration and the tangential ones of rolling or Coulomb sliding.

Each particle holds one event, its earliest, as (time ``ev_t``, code ``ev_p``,
partner's collision count ``ev_c``).  Codes: a partner particle (>= 0), a wall
(-1 left, -2 right, -3 bottom, -4 top), a cell crossing (-5 .. -8), none (-9),
a sliding resting particle starting to roll (-10).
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
from ._roots import gap_closes, pair_closes, pair_closes_accel

X, Y, VX, VY, T, R, AX, AY, W, M, AW = range(11)
NCOL = 11
ACCEL = (AX, AY, AW)    # EDState.accel's columns
CROSS_XP, CROSS_XM, CROSS_YP, CROSS_YM, NONE, ROLL = -5, -6, -7, -8, -9, -10
FREE = -1          # rest[i]: flying; w in 0..3: resting on wall w (rolling or smooth); w + 4: sliding on it
# wall normals (from the wall into the domain), order left, right, bottom, top; tangent t = (-n_y, n_x)
NX = (1.0, -1.0, 0.0, 0.0)
NY = (0.0, 0.0, 1.0, -1.0)
INF = math.inf
MAX_OVERLAP = 0  # index in fstat


@njit(cache=True, error_model="numpy", inline="always")
def at(P, i, t):
    """(x, y, vx, vy) of particle i at time t."""
    s = t - P[i, T]
    ax, ay = P[i, AX], P[i, AY]
    return (P[i, X] + (P[i, VX] + 0.5 * ax * s) * s, P[i, Y] + (P[i, VY] + 0.5 * ay * s) * s,
            P[i, VX] + ax * s, P[i, VY] + ay * s)


@njit(cache=True, error_model="numpy", inline="always")
def spin_at(P, i, t):
    """omega (rad/s) of particle i at time t."""
    return P[i, W] + P[i, AW] * (t - P[i, T])


@njit(cache=True, error_model="numpy", inline="always")
def wall_gap(w, x, y, vx, vy, r, pos, gx, gy):
    """(h, dh/dt, d2h/dt2) of the gap between a particle's surface and wall w; (gx, gy) its acceleration."""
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
def predict(i, t, notify, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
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
    ax, ay = P[i, AX], P[i, AY]
    x = P[i, X] + (P[i, VX] + 0.5 * ax * s0) * s0
    y = P[i, Y] + (P[i, VY] + 0.5 * ay * s0) * s0
    vx = P[i, VX] + ax * s0
    vy = P[i, VY] + ay * s0
    r = P[i, R]
    ci, cj = cx[i], cy[i]
    # The cell exit first: a tight bound makes 'earlier than best' rare below.
    best, bp = first_crossing(x, y, vx, vy, ci, cj, size, ax, ay)
    best += t
    bc = 0
    rw = rest[i]
    if rw >= 4:
        # sliding on wall rw - 4: the slip u_t = v.t - r omega changes at a constant rate; it stops -> rolling
        w = rw - 4
        tx, ty = -NY[w], NX[w]
        ut = vx * tx + vy * ty - r * (P[i, W] + P[i, AW] * s0)
        rate = ax * tx + ay * ty - r * P[i, AW]
        if ut * rate < 0.0:
            tr = t - ut / rate
            if tr < best:
                best, bp = tr, ROLL

    for w in range(4):
        if has_wall[w]:
            h, u, a = wall_gap(w, x, y, vx, vy, r, wall_pos[w], ax, ay)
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
                # straight relative lines if both accelerate alike: it cannot meet again)
                if k != i and cx[k] == qx and cy[k] == qy:
                    kax, kay = P[k, AX], P[k, AY]
                    same = (kax == ax) & (kay == ay)
                    if lp == k and lastp[k] == i and same:
                        k = nxt[k]
                        continue
                    sk = t - P[k, T]
                    dx = x - (P[k, X] + (P[k, VX] + 0.5 * kax * sk) * sk)
                    dy = y - (P[k, Y] + (P[k, VY] + 0.5 * kay * sk) * sk)
                    dvx = vx - (P[k, VX] + kax * sk)
                    dvy = vy - (P[k, VY] + kay * sk)
                    sig = r + P[k, R]
                    d2 = dx * dx + dy * dy
                    if d2 < sig * sig:
                        ov = sig - math.sqrt(d2)
                        if ov > fstat[MAX_OVERLAP]:
                            fstat[MAX_OVERLAP] = ov
                    if same:
                        tk = t + pair_closes(dx, dy, dvx, dvy, sig)
                    else:   # a resting particle and another (rare): a quartic
                        tk = t + pair_closes_accel(dx, dy, dvx, dvy, ax - kax, ay - kay, sig)
                    if tk < best:
                        best, bp, bc = tk, k, count[k]
                    if notify and tk < ev_t[k]:
                        ev_t[k], ev_p[k], ev_c[k] = tk, i, cnt_i
                        tree_update(tt, ti, k, tk)
                k = nxt[k]

    ev_t[i], ev_p[i], ev_c[i] = best, bp, bc
    tree_update(tt, ti, i, best)

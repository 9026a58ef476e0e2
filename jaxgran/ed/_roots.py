"""Event times: first roots of the gap functions, in round-off-stable form.

Roots of A s^2 + B s + C use q = -(B + sign(B) sqrt(B^2 - 4AC)) / 2 and the pair
q/A, C/q, so no root is the small difference of two large numbers.
"""

from __future__ import annotations

import math

from numba import njit

INF = math.inf


@njit(cache=True, error_model="numpy", inline="always")
def gap_closes(h, u, a):
    """Earliest s >= 0 at which the gap h + u s + a s^2 / 2 closes; inf if never.

    h: gap (m), u: its rate (m/s, < 0 closing), a: its second derivative (m/s^2).
    Used for walls (gravity makes the gap parabolic) and cell boundaries.
    A gap h <= 0 counts as touching: closing now (s = 0) if u < 0, else the
    return time -2u/a of the parabola (a < 0), so a gap just closed by the
    current event is not found again at s = 0.
    """
    h = max(h, 0.0)  # touching; the formulas below then give 0 and -2u/a
    disc = u * u - 2.0 * a * h
    sq = math.sqrt(max(disc, 0.0))
    closing = 2.0 * h / (sq - u)    # u < 0: C/q, q = (-u + sqrt) / 2 > 0
    returning = (u + sq) / (-a)     # u >= 0, a < 0: q/A, q = -(u + sqrt) / 2 < 0
    # branch-free selects: the sign of u is a coin toss for cell boundaries
    s = closing if u < 0.0 else returning
    ok = ((u < 0.0) & (disc >= 0.0)) | ((u >= 0.0) & (a < 0.0))
    return s if ok else INF


@njit(cache=True, error_model="numpy", inline="always")
def pair_closes(dx, dy, dvx, dvy, sigma):
    """Earliest s >= 0 at which |dr + dv s| = sigma (contact); inf if never.

    dr = r1 - r2 (m), dv = v1 - v2 (m/s); under a common gravity the relative
    motion is linear.  A touching or overlapping pair that approaches collides
    now (s = 0); a receding one never does.
    """
    b = dx * dvx + dy * dvy
    c = dx * dx + dy * dy - sigma * sigma
    a = dvx * dvx + dvy * dvy
    disc = b * b - a * c
    # Branch-free: which neighbours approach is a coin toss, and mispredicted
    # branches cost more than the root.  For b < 0 the denominator is > 0.
    s = max(c / (math.sqrt(max(disc, 0.0)) - b), 0.0)   # C/q, q = -b + sqrt > 0
    return s if (b < 0.0) & (disc >= 0.0) else INF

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


@njit(cache=True, error_model="numpy", inline="always")
def _f(dx, dy, dvx, dvy, dax, day, sigma, s):
    """|dr + dv s + da s^2 / 2|^2 - sigma^2 (m^2)."""
    px = dx + (dvx + 0.5 * dax * s) * s
    py = dy + (dvy + 0.5 * day * s) * s
    return px * px + py * py - sigma * sigma


@njit(cache=True, error_model="numpy", inline="always")
def _c(dx, dy, dvx, dvy, dax, day, s):
    """p . p' (half the derivative of _f), p = dr + dv s + da s^2 / 2."""
    px = dx + (dvx + 0.5 * dax * s) * s
    py = dy + (dvy + 0.5 * day * s) * s
    return px * (dvx + dax * s) + py * (dvy + day * s)


@njit(cache=True, error_model="numpy")
def _c_root(dx, dy, dvx, dvy, dax, day, a, b):
    """The root of _c in [a, b] where _c is monotone and changes sign, else -1; bisection."""
    ca = _c(dx, dy, dvx, dvy, dax, day, a)
    if not b > a or (ca < 0.0) == (_c(dx, dy, dvx, dvy, dax, day, b) < 0.0):
        return -1.0
    for _ in range(200):
        m = 0.5 * (a + b)
        if m <= a or m >= b:
            break
        cm = _c(dx, dy, dvx, dvy, dax, day, m)
        if (cm < 0.0) == (ca < 0.0):
            a, ca = m, cm
        else:
            b = m
    return 0.5 * (a + b)


@njit(cache=True, error_model="numpy")
def pair_closes_accel(dx, dy, dvx, dvy, dax, day, sigma):
    """``pair_closes`` for a relative acceleration da = a1 - a2 != 0 (m/s^2).

    Met when one disk rests on a wall (it does not fall) and the other flies:
    the gap |dr + dv s + da s^2 / 2| - sigma is then a quartic's root.  The
    quartic f = |p|^2 - sigma^2 is monotone between the roots of f' = 2 p.p',
    a cubic, whose own monotone pieces lie between the roots of a quadratic;
    each root is bracketed and bisected, so none is lost to a closed form's
    round-off.  Beyond s_max (the distance grows as |da| s^2 / 2) there is no
    contact.  As in ``pair_closes``: touching (f <= 0) and approaching is a
    collision now; touching and receding looks for the return.
    """
    a1 = math.sqrt(dax * dax + day * day)
    dr = math.sqrt(dx * dx + dy * dy)
    dv = math.sqrt(dvx * dvx + dvy * dvy)
    smax = (dv + math.sqrt(dv * dv + 2.0 * a1 * (dr + sigma))) / a1
    # the cubic c = p.p' is monotone between the roots of c' = 1.5 |da|^2 s^2 + 3 dv.da s + |dv|^2 + dr.da
    qa = 1.5 * a1 * a1
    qb = 3.0 * (dvx * dax + dvy * day)
    qc = dvx * dvx + dvy * dvy + dx * dax + dy * day
    disc = qb * qb - 4.0 * qa * qc
    p1 = p2 = 0.0
    if disc > 0.0:
        sq = math.sqrt(disc)
        qq = -0.5 * (qb + (sq if qb >= 0.0 else -sq))
        u1 = qq / qa
        u2 = qc / qq if qq != 0.0 else u1
        p1 = min(max(min(u1, u2), 0.0), smax)
        p2 = min(max(max(u1, u2), 0.0), smax)
    # f's critical points in (0, smax), in order (-1: none)
    r1 = _c_root(dx, dy, dvx, dvy, dax, day, 0.0, p1)
    r2 = _c_root(dx, dy, dvx, dvy, dax, day, p1, p2)
    r3 = _c_root(dx, dy, dvx, dvy, dax, day, p2, smax)
    # the first piece on which f decreases and reaches 0
    a = 0.0
    fa = _f(dx, dy, dvx, dvy, dax, day, sigma, 0.0)
    for k in range(4):
        b = r1 if k == 0 else (r2 if k == 1 else (r3 if k == 2 else smax))
        if not b > a:
            continue
        fb = _f(dx, dy, dvx, dvy, dax, day, sigma, b)
        if _c(dx, dy, dvx, dvy, dax, day, 0.5 * (a + b)) < 0.0:   # f decreases on (a, b)
            if fa <= 0.0:
                return a
            if fb <= 0.0:
                for _ in range(200):   # f(a) > 0 >= f(b): bisect, keeping the gap side
                    m = 0.5 * (a + b)
                    if m <= a or m >= b:
                        break
                    if _f(dx, dy, dvx, dvy, dax, day, sigma, m) > 0.0:
                        a = m
                    else:
                        b = m
                return a
        a, fa = b, fb
    return INF

"""The event loop (numba): pop the earliest event, apply it, re-predict what it touched.

Every particle holds one queued event, its earliest (``_predict``); the times
sit in a tournament tree (``_queue``), so an event costs O(log N) plus a scan of
the neighbouring cells of the particles it touches.  A pair event whose
partner has collided since it was predicted is stale: the particle is just
re-predicted.  Particles not touched by an event are not advanced.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._cells import cell_hash, cell_insert, cell_remove, cells_build
from ._law import collide_kernel
from ._predict import CROSS_XM, CROSS_XP, CROSS_YM, CROSS_YP, NONE, M, R, T, VX, VY, W, X, Y, at, predict, wall_gap
from ._queue import tree_build

INF = math.inf
# status codes returned by run()
OK, COLLAPSE, EVENT_LIMIT, STALLED = 0, 1, 2, 3
# integer statistics
N_PAIR, N_WALL, N_CROSS, N_STALE, N_EVENTS, N_TC, N_SMOOTH = range(7)
# float statistics
MAX_OVERLAP, T_FAIL = range(2)
# wall normals (from the wall into the domain), order left, right, bottom, top
_NX = (1.0, -1.0, 0.0, 0.0)
_NY = (0.0, 0.0, 1.0, -1.0)


@njit(cache=True, error_model="numpy", inline="always")
def advance(P, i, t, gx, gy):
    """Move particle i's stored state to time t."""
    P[i, X], P[i, Y], P[i, VX], P[i, VY] = at(P, i, t, gx, gy)
    P[i, T] = t


@njit(cache=True, error_model="numpy")
def sweep_overlap(t, P, cx, cy, head, nxt, mask, shift, gx, gy, wall_pos, has_wall, xs, ys):
    """Largest overlap (m) between any two particles or a particle and a wall at t."""
    n = P.shape[0]
    for i in range(n):
        xs[i], ys[i] = at(P, i, t, gx, gy)[:2]
    worst = 0.0
    for i in range(n):
        r = P[i, R]
        for w in range(4):
            if has_wall[w]:
                worst = max(worst, -wall_gap(w, xs[i], ys[i], 0.0, 0.0, r, wall_pos[w], gx, gy)[0])
        for qx in range(cx[i] - 1, cx[i] + 2):
            for qy in range(cy[i] - 1, cy[i] + 2):
                k = head[cell_hash(qx, qy, mask, shift)]
                while k >= 0:
                    if k > i and cx[k] == qx and cy[k] == qy:
                        dx = xs[i] - xs[k]
                        dy = ys[i] - ys[k]
                        sig = r + P[k, R]
                        d2 = dx * dx + dy * dy
                        if d2 < sig * sig:
                            worst = max(worst, sig - math.sqrt(d2))
                    k = nxt[k]
    return worst


@njit(cache=True, error_model="numpy", inline="always")
def _tc_model(since, eps, beta0, tc, tc_smooth, istat):
    """(eps, beta0) of a collision ``since`` s after a partner's previous one."""
    if since >= tc:
        return eps, beta0
    istat[N_TC] += 1
    if since >= tc_smooth:
        return 1.0, beta0       # elastic; friction still acts
    istat[N_SMOOTH] += 1
    return 1.0, -1.0            # elastic and smooth: no dissipation at all


@njit(cache=True, error_model="numpy", inline="always")
def _streak(i, t, tlast, streak, min_dt):
    """Count consecutive collisions of i less than min_dt apart; return the count."""
    if t - tlast[i] < min_dt:
        streak[i] += 1
    else:
        streak[i] = 0
    tlast[i] = t
    return streak[i]


@njit(cache=True, error_model="numpy")
def _log(clog_i, clog_f, k, b, i, j, nx, ny, pn, pt):
    """Write collision row k, doubling the logs when full; returns the logs."""
    if k >= clog_i.shape[0]:
        grown_i = np.empty((2 * clog_i.shape[0] + 16, 3), dtype=np.int64)
        grown_f = np.empty((2 * clog_i.shape[0] + 16, 4))
        grown_i[:k] = clog_i[:k]
        grown_f[:k] = clog_f[:k]
        clog_i, clog_f = grown_i, grown_f
    clog_i[k, 0], clog_i[k, 1], clog_i[k, 2] = b, i, j
    clog_f[k, 0], clog_f[k, 1], clog_f[k, 2], clog_f[k, 3] = nx, ny, pn, pt
    return clog_i, clog_f


@njit(cache=True, error_model="numpy")
def start(P, t, size, gx, gy, wall_pos, has_wall, count, lastp, fstat):
    """A fresh engine at time t: the cell list and every particle's first event.

    Returns (cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c); count and
    lastp are the (fresh) collision counts and last partners.
    """
    n = P.shape[0]
    cx, cy, head, nxt, prv, mask, shift = cells_build(P[:, X].copy(), P[:, Y].copy(), n, size)
    # each particle's earliest event: time, code, partner's count (see _predict)
    ev_t, ev_p, ev_c = np.full(n + 1, INF), np.full(n, NONE, dtype=np.int64), np.zeros(n, dtype=np.int64)
    tt, ti = tree_build(ev_t, n)
    for i in range(n):
        predict(i, t, False, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
    return cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c


@njit(cache=True, error_model="numpy")
def run(P, cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop,
        gx, gy, wall_pos, has_wall, q, law, tc, tc_smooth, min_dt, max_streak, t_out, size,
        rec_states, rec_impacts, rec_impulse, rec_wall,
        out_x, out_v, out_w, impacts, impulse, wall_imp, max_events, istat, fstat, fail,
        rec_contacts, clog_i, clog_f):
    """Run events from t_out[0] to t_out[-1], recording at t_out[1:].

    The engine's state is updated in place, so that a later call continues
    the event sequence exactly: P (particles, each at its own time), the cell
    list (cx, cy, head, nxt, prv), each particle's queued event (ev_t, ev_p,
    ev_c, from ``start`` or the previous call), its collision count, last
    partner, last collision time and collapse streak, and ``loop`` =
    (events in a row at one time, that time).  Every event earlier than
    t_out[-1] is done on return; the queue holds the rest.

    law = (eps, mu, beta0, eps_wall, mu_wall, beta0_wall).  TC model: a
    collision in which a partner collided less than ``tc`` before is elastic
    (eps -> 1), less than ``tc_smooth`` before also smooth (beta0 -> -1).
    Bin k is [t_out[k], t_out[k+1]); the state at t_out[k] is the one just
    before events at exactly t_out[k].  Returns a status code; on failure
    ``fail`` = (particle, partner code) and fstat[T_FAIL] the time.

    rec_contacts: log every collision with an impulse as a row of
    ``clog_i`` (bin, i, partner: j >= 0 or the wall code -1..-4) and
    ``clog_f`` (n_x, n_y from the partner into i, P_n, P_t on i); the logs
    grow as needed.  Returns (status, clog_i, clog_f, rows used).
    """
    n = P.shape[0]
    K = t_out.shape[0] - 1
    eps, mu, beta0, eps_w, mu_w, beta0_w = law[0], law[1], law[2], law[3], law[4], law[5]
    xs = np.empty(n)
    ys = np.empty(n)
    # the tree is a function of its leaves (left wins ties): rebuilt, it is the one left by the last call
    tt, ti = tree_build(ev_t, n)
    t = t_out[0]
    fstat[MAX_OVERLAP] = max(fstat[MAX_OVERLAP],
                             sweep_overlap(t, P, cx, cy, head, nxt, mask, shift, gx, gy, wall_pos, has_wall, xs, ys))

    # a loop that stops advancing time is collapse even when no collision streak shows it
    max_same = 1000000 + 100 * n
    same = np.int64(loop[0])
    t_prev = loop[1]
    kout = 1
    nlog = 0
    while True:
        i = ti[1]
        t = tt[1]
        while kout <= K and t >= t_out[kout]:
            tk = t_out[kout]
            if rec_states:
                for p in range(n):
                    out_x[kout, p, 0], out_x[kout, p, 1], out_v[kout, p, 0], out_v[kout, p, 1] = at(P, p, tk, gx, gy)
                    out_w[kout, p] = P[p, W]
            fstat[MAX_OVERLAP] = max(fstat[MAX_OVERLAP], sweep_overlap(
                tk, P, cx, cy, head, nxt, mask, shift, gx, gy, wall_pos, has_wall, xs, ys))
            kout += 1
        if kout > K:
            loop[0], loop[1] = same, t_prev
            return OK, clog_i, clog_f, nlog
        b = kout - 1

        istat[N_EVENTS] += 1
        if istat[N_EVENTS] > max_events:
            fail[0], fail[1], fstat[T_FAIL] = i, ev_p[i], t
            return EVENT_LIMIT, clog_i, clog_f, nlog
        if t == t_prev:
            same += 1
            if same > max_same:
                fail[0], fail[1], fstat[T_FAIL] = i, ev_p[i], t
                return STALLED, clog_i, clog_f, nlog
        else:
            same = 0
            t_prev = t

        code = ev_p[i]
        if code >= 0:
            j = code
            if count[j] != ev_c[i]:
                istat[N_STALE] += 1
                predict(i, t, False, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                        wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
                continue
            advance(P, i, t, gx, gy)
            advance(P, j, t, gx, gy)
            dx = P[i, X] - P[j, X]
            dy = P[i, Y] - P[j, Y]
            dist = math.sqrt(dx * dx + dy * dy)
            ov = P[i, R] + P[j, R] - dist
            if ov > fstat[MAX_OVERLAP]:
                fstat[MAX_OVERLAP] = ov
            e, b0 = _tc_model(t - max(tlast[i], tlast[j]), eps, beta0, tc, tc_smooth, istat)
            (P[i, VX], P[i, VY], P[i, W], P[j, VX], P[j, VY], P[j, W], pn, pt) = collide_kernel(
                dx / dist, dy / dist, P[i, VX], P[i, VY], P[i, W], P[j, VX], P[j, VY], P[j, W],
                P[i, R], P[j, R], P[i, M], P[j, M], e, mu, b0, q)
            istat[N_PAIR] += 1
            if (_streak(i, t, tlast, streak, min_dt) >= max_streak
                    or _streak(j, t, tlast, streak, min_dt) >= max_streak):
                fail[0], fail[1], fstat[T_FAIL] = i, j, t
                return COLLAPSE, clog_i, clog_f, nlog
            count[i] += 1
            count[j] += 1
            lastp[i] = j
            lastp[j] = i
            if rec_impacts:
                impacts[b, i] += 1
                impacts[b, j] += 1
            if rec_impulse:
                impulse[b, i] += pn
                impulse[b, j] += pn
            if rec_contacts and (pn != 0.0 or pt != 0.0):
                clog_i, clog_f = _log(clog_i, clog_f, nlog, b, i, j, dx / dist, dy / dist, pn, pt)
                nlog += 1
            predict(i, t, True, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
            predict(j, t, True, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        elif code >= -4:
            w = -1 - code
            advance(P, i, t, gx, gy)
            nx, ny = _NX[w], _NY[w]
            e, b0 = _tc_model(t - tlast[i], eps_w, beta0_w, tc, tc_smooth, istat)
            (P[i, VX], P[i, VY], P[i, W], _, _, _, pn, pt) = collide_kernel(
                nx, ny, P[i, VX], P[i, VY], P[i, W], 0.0, 0.0, 0.0, P[i, R], P[i, R], P[i, M], INF,
                e, mu_w, b0, q)
            istat[N_WALL] += 1
            if _streak(i, t, tlast, streak, min_dt) >= max_streak:
                fail[0], fail[1], fstat[T_FAIL] = i, code, t
                return COLLAPSE, clog_i, clog_f, nlog
            count[i] += 1
            lastp[i] = code
            if rec_impacts:
                impacts[b, i] += 1
            if rec_impulse:
                impulse[b, i] += pn
            if rec_contacts and (pn != 0.0 or pt != 0.0):
                clog_i, clog_f = _log(clog_i, clog_f, nlog, b, i, code, nx, ny, pn, pt)
                nlog += 1
            if rec_wall:
                # the particle pushes the wall with minus the impulse pn n + pt t it receives
                wall_imp[b, w, 0] -= pn * nx - pt * ny
                wall_imp[b, w, 1] -= pn * ny + pt * nx
            predict(i, t, True, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        elif code >= CROSS_YM:
            advance(P, i, t, gx, gy)  # keeps each flight's expansion short
            cell_remove(i, cx, cy, head, nxt, prv, mask, shift)
            if code == CROSS_XP:
                cx[i] += 1
            elif code == CROSS_XM:
                cx[i] -= 1
            elif code == CROSS_YP:
                cy[i] += 1
            else:
                cy[i] -= 1
            cell_insert(i, cx, cy, head, nxt, prv, mask, shift)
            istat[N_CROSS] += 1
            # particles now in reach were not in each other's 3 x 3 blocks: tell them
            predict(i, t, True, P, count, lastp, cx, cy, head, nxt, mask, shift, size, gx, gy,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        else:  # pragma: no cover - an event 'none' has t = inf and ends the run above
            return OK, clog_i, clog_f, nlog

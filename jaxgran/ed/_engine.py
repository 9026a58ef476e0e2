"""The event loop (numba): pop the earliest event, apply it, re-predict what it touched.

Every particle holds one queued event, its earliest (``_predict``); the times
sit in a tournament tree (``_queue``), so an event costs O(log N) plus a scan of
the neighbouring cells of the particles it touches.  A pair event whose
partner has collided since it was predicted is stale: the particle is just
re-predicted.  Particles not touched by an event are not advanced.

Resting contacts (``_rest``): a wall collision pressed by gravity whose
outgoing normal speed u would give a flight 2 u / |g_n| shorter than tc (and
that the TC model left dissipative), or u = 0, puts the particle at rest on
the wall; a collision with a resting particle keeps it there if its normal
speed is 0 or, in a dissipative collision, below that same |g_n| tc / 2, and
else releases it (into the wall: the wall collision follows at once).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._cells import cell_hash, cell_insert, cell_remove, cells_build
from ._law import collide_kernel
from ._predict import (ACCEL, AW, AX, AY, CROSS_XM, CROSS_XP, CROSS_YM, CROSS_YP, FREE, NCOL, NONE, NX, NY,  # noqa: F401
                       ROLL, M, R, T, VX, VY, W, X, Y, at, predict, spin_at, wall_gap)
from ._queue import tree_build
from ._rest import fly, land, normal_speed, slide

INF = math.inf
# status codes returned by run()
OK, COLLAPSE, EVENT_LIMIT, STALLED = 0, 1, 2, 3
# STALLED: more than STALL_EVENTS + STALL_EVENTS_PER_PARTICLE * N events in a row at one time
STALL_EVENTS, STALL_EVENTS_PER_PARTICLE = 1_000_000, 100
# integer statistics
N_PAIR, N_WALL, N_CROSS, N_STALE, N_EVENTS, N_TC, N_SMOOTH, N_LAND, N_ROLL = range(9)
N_ISTAT = 9
# float statistics
MAX_OVERLAP, T_FAIL = range(2)


@njit(cache=True, error_model="numpy", inline="always")
def advance(P, i, t):
    """Move particle i's stored state to time t."""
    P[i, X], P[i, Y], P[i, VX], P[i, VY] = at(P, i, t)
    P[i, W] = spin_at(P, i, t)
    P[i, T] = t


@njit(cache=True, error_model="numpy")
def sweep_overlap(t, P, cx, cy, head, nxt, mask, shift, wall_pos, has_wall, xs, ys):
    """Largest overlap (m) between any two particles or a particle and a wall at t."""
    n = P.shape[0]
    for i in range(n):
        xs[i], ys[i] = at(P, i, t)[:2]
    worst = 0.0
    for i in range(n):
        r = P[i, R]
        for w in range(4):
            if has_wall[w]:
                worst = max(worst, -wall_gap(w, xs[i], ys[i], 0.0, 0.0, r, wall_pos[w], 0.0, 0.0)[0])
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
def _hold(P, rest, p, dissipative, gx, gy, tc, wall_pos, mu_w, beta0_w, q, rec_wall, wall_imp, b):
    """After a collision of particle p resting on a wall: keep it there, or release it."""
    w = rest[p] & 3
    un = normal_speed(P, p, w)
    gn = gx * NX[w] + gy * NY[w]
    if un == 0.0 or (dissipative and abs(un) <= -0.5 * gn * tc):
        land(P, p, w, wall_pos[w])
        slide(P, rest, p, w, gx, gy, mu_w, beta0_w, q, False)
        if rec_wall:   # the wall took the normal momentum m u_n it removed
            wall_imp[b, w, 0] += P[p, M] * un * NX[w]
            wall_imp[b, w, 1] += P[p, M] * un * NY[w]
    else:
        fly(P, rest, p, gx, gy)


@njit(cache=True, error_model="numpy")
def rest_force(P, rest, gx, gy, F):
    """F (4, 2): the force (N) the resting particles exert on each wall, m (g - a) each."""
    F[:] = 0.0
    for p in range(P.shape[0]):
        if rest[p] != FREE:
            w = rest[p] & 3
            F[w, 0] += P[p, M] * (gx - P[p, AX])
            F[w, 1] += P[p, M] * (gy - P[p, AY])


@njit(cache=True, error_model="numpy", inline="always")
def _push(wall_imp, b, F, t, t_f):
    """Add the resting particles' wall forces F over [t_f, t] to bin b; return t."""
    s = t - t_f
    for w in range(4):
        wall_imp[b, w, 0] += F[w, 0] * s
        wall_imp[b, w, 1] += F[w, 1] * s
    return t


@njit(cache=True, error_model="numpy")
def start(P, rest, t, size, wall_pos, has_wall, count, lastp, fstat):
    """A fresh engine at time t: the cell list and every particle's first event.

    Returns (cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c); rest, count
    and lastp are the (fresh) resting contacts, collision counts and last partners.
    """
    n = P.shape[0]
    cx, cy, head, nxt, prv, mask, shift = cells_build(P[:, X].copy(), P[:, Y].copy(), n, size)
    # each particle's earliest event: time, code, partner's count (see _predict)
    ev_t, ev_p, ev_c = np.full(n + 1, INF), np.full(n, NONE, dtype=np.int64), np.zeros(n, dtype=np.int64)
    tt, ti = tree_build(ev_t, n)
    for i in range(n):
        predict(i, t, False, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
    return cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c


@njit(cache=True, error_model="numpy")
def run(P, rest, cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop,
        gx, gy, wall_pos, has_wall, q, law, tc, tc_smooth, min_dt, max_streak, t_out, size,
        rec_states, rec_impacts, rec_impulse, rec_wall,
        out_x, out_v, out_w, impacts, impulse, wall_imp, max_events, istat, fstat, fail,
        rec_contacts, clog_i, clog_f, nlog, bin0):
    """Run events from t_out[0] to t_out[-1], recording at t_out[1:].

    The engine's state is updated in place, so that a later call continues
    the event sequence exactly: P (particles, each at its own time, with its
    acceleration), ``rest`` (each particle's resting contact), the cell
    list (cx, cy, head, nxt, prv), each particle's queued event (ev_t, ev_p,
    ev_c, from ``start`` or the previous call), its collision count, last
    partner, last collision time and collapse streak, and ``loop`` =
    (events in a row at one time, that time).  Every event earlier than
    t_out[-1] is done on return; the queue holds the rest.

    law = (eps, mu, beta0, eps_wall, mu_wall, beta0_wall).  TC model: a
    collision in which a partner collided less than ``tc`` before is elastic
    (eps -> 1), less than ``tc_smooth`` before also smooth (beta0 -> -1).
    Resting contacts: see the module docstring; wall_imp includes their
    forces m (g - a) on the walls.  Bin k is [t_out[k], t_out[k+1]); the
    state at t_out[k] is the one just before events at exactly t_out[k].  Returns a status code; on failure
    ``fail`` = (particle, partner code) and fstat[T_FAIL] the time.

    rec_contacts: log every collision with an impulse as a row of
    ``clog_i`` (bin, i, partner: j >= 0 or the wall code -1..-4) and
    ``clog_f`` (n_x, n_y from the partner into i, P_n, P_t on i), from row
    ``nlog`` on; the logged bin is ``bin0`` + the bin of this call's t_out,
    so that a run cut into calls (pass each call the logs and row count the
    previous one returned, and the index of its t_out[0] in the whole run's
    output times) logs the whole run's bins.  The logs grow as needed.  Only
    collisions are logged: the weight and friction of resting contacts (in
    wall_imp) and the normal momentum a landing removes are not.
    Returns (status, clog_i, clog_f, rows used).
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
                             sweep_overlap(t, P, cx, cy, head, nxt, mask, shift, wall_pos, has_wall, xs, ys))

    F = np.zeros((4, 2))          # the resting particles' forces on the walls (wall_impulse record)
    if rec_wall:
        rest_force(P, rest, gx, gy, F)
    t_f = t

    # a loop that stops advancing time is collapse even when no collision streak shows it:
    # more than this many events without time advancing (a resting pile's legitimate
    # simultaneous events are far fewer than 100 per particle)
    max_same = STALL_EVENTS + STALL_EVENTS_PER_PARTICLE * n
    same = np.int64(loop[0])
    t_prev = loop[1]
    kout = 1
    while True:
        i = ti[1]
        t = tt[1]
        while kout <= K and t >= t_out[kout]:
            tk = t_out[kout]
            if rec_states:
                for p in range(n):
                    out_x[kout, p, 0], out_x[kout, p, 1], out_v[kout, p, 0], out_v[kout, p, 1] = at(P, p, tk)
                    out_w[kout, p] = spin_at(P, p, tk)
            fstat[MAX_OVERLAP] = max(fstat[MAX_OVERLAP], sweep_overlap(
                tk, P, cx, cy, head, nxt, mask, shift, wall_pos, has_wall, xs, ys))
            if rec_wall:
                t_f = _push(wall_imp, kout - 1, F, tk, t_f)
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
                predict(i, t, False, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                        wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
                continue
            advance(P, i, t)
            advance(P, j, t)
            dx = P[i, X] - P[j, X]
            dy = P[i, Y] - P[j, Y]
            dist = math.sqrt(dx * dx + dy * dy)
            ov = P[i, R] + P[j, R] - dist
            if ov > fstat[MAX_OVERLAP]:
                fstat[MAX_OVERLAP] = ov
            since = t - max(tlast[i], tlast[j])
            e, b0 = _tc_model(since, eps, beta0, tc, tc_smooth, istat)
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
                clog_i, clog_f = _log(clog_i, clog_f, nlog, bin0 + b, i, j, dx / dist, dy / dist, pn, pt)
                nlog += 1
            if rest[i] != FREE or rest[j] != FREE:
                if rec_wall:
                    t_f = _push(wall_imp, b, F, t, t_f)
                if rest[i] != FREE:
                    _hold(P, rest, i, since >= tc, gx, gy, tc, wall_pos, mu_w, beta0_w, q, rec_wall, wall_imp, b)
                if rest[j] != FREE:
                    _hold(P, rest, j, since >= tc, gx, gy, tc, wall_pos, mu_w, beta0_w, q, rec_wall, wall_imp, b)
                if rec_wall:
                    rest_force(P, rest, gx, gy, F)
            predict(i, t, True, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
            predict(j, t, True, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        elif code >= -4:
            w = -1 - code
            advance(P, i, t)
            nx, ny = NX[w], NY[w]
            since = t - tlast[i]
            e, b0 = _tc_model(since, eps_w, beta0_w, tc, tc_smooth, istat)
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
                clog_i, clog_f = _log(clog_i, clog_f, nlog, bin0 + b, i, code, nx, ny, pn, pt)
                nlog += 1
            if rec_wall:
                # the particle pushes the wall with minus the impulse pn n + pt t it receives
                wall_imp[b, w, 0] -= pn * nx - pt * ny
                wall_imp[b, w, 1] -= pn * ny + pt * nx
            if rest[i] != FREE:   # resting on another wall (a corner): held or released
                if rec_wall:
                    t_f = _push(wall_imp, b, F, t, t_f)
                _hold(P, rest, i, since >= tc, gx, gy, tc, wall_pos, mu_w, beta0_w, q, rec_wall, wall_imp, b)
                if rec_wall:
                    rest_force(P, rest, gx, gy, F)
            elif gx * nx + gy * ny < 0.0:
                # gravity presses it on: it rests if it would fly off for less than tc
                un = normal_speed(P, i, w)
                if un == 0.0 or (since >= tc and un <= -0.5 * (gx * nx + gy * ny) * tc):
                    if rec_wall:
                        t_f = _push(wall_imp, b, F, t, t_f)
                    land(P, i, w, wall_pos[w])
                    slide(P, rest, i, w, gx, gy, mu_w, beta0_w, q, False)
                    istat[N_LAND] += 1
                    if rec_wall:
                        wall_imp[b, w, 0] += P[i, M] * un * nx
                        wall_imp[b, w, 1] += P[i, M] * un * ny
                        rest_force(P, rest, gx, gy, F)
            predict(i, t, True, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        elif code >= CROSS_YM:
            advance(P, i, t)  # keeps each flight's expansion short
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
            predict(i, t, True, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        elif code == ROLL:
            # a sliding resting particle's slip reaches zero: it rolls (on a steep wall it may slide on)
            advance(P, i, t)
            w = rest[i] - 4
            if rec_wall:
                t_f = _push(wall_imp, b, F, t, t_f)
            P[i, W] = (P[i, VX] * -NY[w] + P[i, VY] * NX[w]) / P[i, R]
            slide(P, rest, i, w, gx, gy, mu_w, beta0_w, q, True)
            if rec_wall:
                rest_force(P, rest, gx, gy, F)
            istat[N_ROLL] += 1
            count[i] += 1      # its trajectory changed: pair events predicted with it are stale
            predict(i, t, True, P, rest, count, lastp, cx, cy, head, nxt, mask, shift, size,
                    wall_pos, has_wall, ev_t, ev_p, ev_c, tt, ti, fstat)
        else:  # pragma: no cover - an event 'none' has t = inf and ends the run above
            return OK, clog_i, clog_f, nlog

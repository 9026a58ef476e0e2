"""The tangent sweeps: the Jacobian-vector product of ``_loop.solve_at`` (numba), and the
XLA FFI handler that calls it (``_native`` lowers the sweeps' tangent map to it, so that
forward mode -- ``jax.jvp``, ``jax.jacfwd``, ``jaxgran.sensitivity(mode="forward")`` --
runs through the compiled loop instead of the JVP of the vectorised passes).

``tangent`` replays the step's sweeps with ``record`` (as ``_adjoint.adjoint`` does) and
walks the log forwards, carrying each update's tangent: the same piecewise-linear maps as
``_solver._pass``, with JAX's convention at a tie of ``max``/``min`` (half to each side),
so that it equals forward mode through the vectorised passes to round-off, and its
transpose is ``_adjoint.adjoint`` (the tests compare both).  The listed slots' own
tangents come from those of the positions, velocities and parameters in closed form
(``slots_dot``, that of ``_solver.pair_slots_jvp``), only for the slots the sweeps read.
Cost: a replayed solve and one walk of the log, with no tape kept between steps.  The
residual is a diagnostic: its tangent is taken as zero.
"""

import numpy as np
from numba import carray, cfunc, njit, prange

from ._loop import (F32, F64, GAP, I64, IMN, MI, MN, MP, MT, N_ARGS_AT, NX, NY, PN, PT, RI, RP, II, IP,
                    SIGNATURE, TN, TOI, TT, UN0, at_floats, at_operands, frame_buffers, impulse, max_slope, pointer,
                    replay_at, results_at, sizes, start_threads)
from ._native import AT_FLOATS

__all__ = ["tangent", "slot_rows", "slots_dot", "pair_parts", "make_handler", "N_JVP_ARGS", "N_JVP_RETS"]

N_JVP_ARGS, N_JVP_RETS = N_ARGS_AT + len(AT_FLOATS), 8
"""Operands: the step's call's (``_native._at_operands``), then the tangents of its floating
operands ``AT_FLOATS``.  Results: the tangents of its results vel, omega, v_split, pn, pt,
wall_pn, wall_pt, shift."""


# columns of a slot's derivatives (``slots_dot``, ``_adjoint.slots_back``): normal, W_n, W_t,
# targets, time of impact, gap, normal velocity
DNX, DNY, DIMN, DIMT, DTN, DTT, DTAU, DGAP, DUN = range(9)


@njit(cache=True)
def slot_rows(fv, iv, fo, io, v_end, impact):
    """The listed slots, rows of the velocity solve (``fv``) then of the correction alone
    (``fo``): their pairs (i < p), (n_x, n_y, gap, u_n0) and impact flags."""
    mv, mo = fv.shape[0], fo.shape[0]
    ends = np.empty((mv + mo, 2), np.int32)
    geo = np.empty((mv + mo, 4), fv.dtype)
    hit = np.zeros(mv + mo, np.uint8)
    for c in range(v_end.shape[0] - 1):
        for s in range(v_end[c], v_end[c + 1]):
            ends[s, 0], ends[s, 1] = iv[s, 0], iv[s, 1]
            geo[s, 0], geo[s, 1], geo[s, 2], geo[s, 3] = fv[s, NX], fv[s, NY], fv[s, GAP], fv[s, UN0]
            hit[s] = impact[c, iv[s, 0]]
    for s in range(mo):
        ends[mv + s, 0], ends[mv + s, 1] = io[s, 0], io[s, 1]
        geo[mv + s, 0], geo[mv + s, 1], geo[mv + s, 2], geo[mv + s, 3] = fo[s, 0], fo[s, 1], fo[s, 2], fo[s, 3]
    return ends, geo, hit


@njit(inline="always")
def pair_parts(x, x_lo, v, omg, radius, i, p, nx, ny, gap, impact, zero, half, one):
    """What the derivatives of pair (i, p)'s slot (i < p, at i's end; ``nx``, ``ny`` its
    normal) take, in closed form (``_solver.pair_slots_jvp``): d = x_i - x_p, v_ab, d / |d|,
    the time of impact tau and its derivatives (tau = c / q, the root of a tau^2 + b tau + c
    = 0 as ``_loop._listing_at`` finds it: d tau = k_a d.dd + k_b (v_ab.dd + d.dv_ab) + k_d
    v_ab.dv_ab, and k_a / 2 per dc), 1 / |d + v_ab tau|, the slip u_t, and d max(gap, 0) /
    d gap (JAX's half at a tie).  Only an impact into an open gap has a time of impact."""
    two = one + one
    ra, rb = radius[i], radius[p]
    dx = (x[i, 0] - x[p, 0]) + (x_lo[i, 0] - x_lo[p, 0])
    dy = (x[i, 1] - x[p, 1]) + (x_lo[i, 1] - x_lo[p, 1])
    vx, vy = v[i, 0] - v[p, 0], v[i, 1] - v[p, 1]
    d2 = dx * dx + dy * dy
    reach = ra + rb
    tau = k_a = k_b = k_d = zero
    if impact and gap > zero:
        inv_d = one / np.sqrt(d2)
        ux, uy = dx * inv_d, dy * inv_d
        c0, b0, a0 = d2 - reach * reach, two * (dx * vx + dy * vy), vx * vx + vy * vy
        disc = b0 * b0 - two * two * a0 * c0
        sq = np.sqrt(disc) if disc > zero else zero
        s = half / sq if disc > zero else zero
        q_root = half * (sq - b0)
        tau = c0 / q_root
        w = one / q_root
        k_a, k_b, k_d = w * (two + two * two * tau * s * a0), w * tau * (one - two * s * b0), two * two * w * tau * s * c0
        cx, cy = dx + vx * tau, dy + vy * tau
        dc2 = cx * cx + cy * cy
        inv = one / np.sqrt(dc2) if dc2 > zero else zero
    elif d2 > zero:                 # the normal is d / |d|
        ux, uy = nx, ny
        inv = one / np.sqrt(d2)
    else:
        ux = uy = inv = zero
    ut = (vx * -ny + vy * nx) - (ra * omg[i] + rb * omg[p])
    ramp = one if gap > zero else (half if gap == zero else zero)
    return dx, dy, vx, vy, ux, uy, reach, tau, k_a, k_b, k_d, inv, ut, ramp


@njit(cache=True, error_model="numpy")
def slots_dot(ends, geo, hit, need, x, x_lo, v, omg, radius, eps, beta0, w_t, consts, d_x, d_lo, d_v, d_omg, d_r,
              d_im, d_eps, d_beta0):
    """The derivatives (``DNX`` ...) of the listed slots (``slot_rows``) that ``need`` them
    (the others' stay zero) from the tangents of the positions (and their low-order part),
    start velocities, spins, radii, 1/m, eps and beta0: the closed form of
    ``_solver.pair_slots_jvp``, per slot."""
    zero, dt, half, one = consts[0], consts[2], consts[7], consts[8]
    out = np.zeros((ends.shape[0], 9), geo.dtype)
    for s in range(ends.shape[0]):
        if need[s] == 0:
            continue
        i, p = ends[s, 0], ends[s, 1]
        nx, ny, gap, un0, imp = geo[s, 0], geo[s, 1], geo[s, 2], geo[s, 3], hit[s] != 0
        dx, dy, vx, vy, ux, uy, reach, tau, k_a, k_b, k_d, inv, ut, ramp = pair_parts(
            x, x_lo, v, omg, radius, i, p, nx, ny, gap, imp, zero, half, one)
        ddx = (d_x[i, 0] - d_x[p, 0]) + (d_lo[i, 0] - d_lo[p, 0])
        ddy = (d_x[i, 1] - d_x[p, 1]) + (d_lo[i, 1] - d_lo[p, 1])
        dvx, dvy = d_v[i, 0] - d_v[p, 0], d_v[i, 1] - d_v[p, 1]
        dreach = d_r[i] + d_r[p]
        dgap = ux * ddx + uy * ddy - dreach
        dtau = ((k_a * dx + k_b * vx) * ddx + (k_a * dy + k_b * vy) * ddy + (k_b * dx + k_d * vx) * dvx
                + (k_b * dy + k_d * vy) * dvy - k_a * reach * dreach)
        # the normal at the time of impact, n = dc / |dc| with dc = d + v_ab tau
        dcx, dcy = ddx + dvx * tau + vx * dtau, ddy + dvy * tau + vy * dtau
        nd = nx * dcx + ny * dcy
        dnx, dny = inv * (dcx - nx * nd), inv * (dcy - ny * nd)
        dun = dvx * nx + dvy * ny + vx * dnx + vy * dny
        dut = ((dvx * -ny + dvy * nx) + (vx * -dny + vy * dnx) - (radius[i] * d_omg[i] + radius[p] * d_omg[p])
               - (d_r[i] * omg[i] + d_r[p] * omg[p]))
        dimn = d_im[i] + d_im[p]
        r = out[s]
        r[DNX], r[DNY], r[DIMN], r[DIMT], r[DTAU], r[DGAP], r[DUN] = dnx, dny, dimn, w_t * dimn, dtau, dgap, dun
        r[DTN] = -(d_eps[0] * un0 + eps * dun) if imp else -ramp * dgap / dt
        r[DTT] = -(d_beta0[0] * ut + beta0 * dut)
    return out


@njit(inline="always")
def _impulse_dot(p_n, p_t, nx, ny, d_pn, d_pt, d_nx, d_ny):
    """The tangent of the impulse P_n n + P_t t (t = (-n_y, n_x))."""
    return (d_pn * nx + p_n * d_nx - d_pt * ny - p_t * d_ny,
            d_pn * ny + p_n * d_ny + d_pt * nx + p_t * d_nx)


@njit(inline="always")
def _clip_dot(d_b, d_bound, big_b, m1, bound, zero, half, one):
    """The tangent of min(max(B, -bound), bound) (``jnp.clip``; m1 = max(B, -bound))."""
    w2 = max_slope(big_b, -bound, zero, half, one)
    d_m1 = w2 * d_b - (one - w2) * d_bound
    w1 = max_slope(bound, m1, zero, half, one)
    return w1 * d_m1 + (one - w1) * d_bound


@njit(inline="always")
def _split_dot(d_g, big_g, relax, inv_dt, zero, half, one):
    """The tangent of the correction's target -(max(G, 0) + relax min(G, 0)) / dt."""
    return -(max_slope(big_g, zero, zero, half, one) + relax * max_slope(zero, big_g, zero, half, one)) * inv_dt * d_g


@njit(cache=True, error_model="numpy")
def tangent(vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap,
            w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps,
            friction, d_vel, d_omg, d_pn, d_pt, d_wpn, d_wpt, d_x, d_lo, d_v, d_r, d_im, d_ii, d_eps, d_beta0, d_mu,
            d_muw, d_wn, d_wgap, d_wimn, d_wimt, d_wtn, d_wtt, d_wtau, d_wun0,
            t_vel, t_omg, t_vs, t_pn, t_pt, t_wpn, t_wpt, t_shift):
    """One member: from the tangents ``d_*`` of ``_loop.solve_at``'s floating operands (in
    the order of ``_native.AT_FLOATS``; those of eps, beta0, mu and mu_wall arrays of one),
    the tangents ``t_*`` of its results (velocities, spins, split velocities, pair and wall
    impulses, the impacts' shift).  The listed slots' own come in closed form
    (``slots_dot``); a warm start is the velocity solve's slots' (``solve_at``'s)."""
    zero, half_dt, relax, inv_dt, half, one = consts[0], consts[1], consts[3], consts[6], consts[7], consts[8]
    n_col, n_p = partner.shape
    fv, iv, fo, io, wj, wi, v_end, n_end, log, log_at, wpn, wpt, impact = replay_at(
        vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap,
        w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps, friction)
    d_mu, d_muw = d_mu[0], d_muw[0]
    mv, mo, mw = fv.shape[0], fo.shape[0], wj.shape[0]
    ends, rows, hit = slot_rows(fv, iv, fo, io, v_end, impact)
    need = np.zeros(mv + mo, np.uint8)          # the velocity solve's slots, and the visited correction's
    need[:mv] = 1
    for e in range(log.shape[0]):
        if log_at[e, 0] == 2:
            need[mv + log_at[e, 1]] = 1
    ds = slots_dot(ends, rows, hit, need, x, x_lo, v, omg0, radius, eps, beta0, geo[1], consts, d_x, d_lo, d_v, d_omg,
                   d_r, d_im, d_eps, d_beta0)
    dtype = vel0.dtype
    col_v = np.empty(mv, np.int32)
    for c in range(n_col):
        col_v[v_end[c]:v_end[c + 1]] = c

    # the tangents of the state the sweeps start from: each listed slot's impulses and
    # correction, and the velocities after the warm start (``_loop._warm_start``, whose
    # impulses of zero still carry a tangent)
    t_vel[:] = d_vel
    t_omg[:] = d_omg
    t_vs[:] = 0
    tpn, tpt, tq = np.empty(mv, dtype), np.empty(mv, dtype), np.zeros(mv, dtype)
    twn, twt, tqw, tqo = np.empty(mw, dtype), np.empty(mw, dtype), np.zeros(mw, dtype), np.zeros(mo, dtype)
    for s in range(mw):
        j, i = wj[s], wi[s]
        p_n, p_t, nx, ny = wpn0[j, i], wpt0[j, i], w_n[j, i, 0], w_n[j, i, 1]
        twn[s], twt[s] = d_wpn[j, i], d_wpt[j, i]
        ix, iy = impulse(p_n, p_t, nx, ny)
        tix, tiy = _impulse_dot(p_n, p_t, nx, ny, twn[s], twt[s], d_wn[j, i, 0], d_wn[j, i, 1])
        t_vel[i, 0] += d_im[i] * ix + inv_m[i] * tix
        t_vel[i, 1] += d_im[i] * iy + inv_m[i] * tiy
        if friction:
            t_omg[i] -= d_r[i] * p_t * inv_i[i] + radius[i] * twt[s] * inv_i[i] + radius[i] * p_t * d_ii[i]
    for s in range(mv):
        c, i, p = col_v[s], iv[s, 0], iv[s, 1]
        r = fv[s]
        p_n, p_t, nx, ny = pn0[c, i], pt0[c, i] if friction else zero, r[NX], r[NY]
        tpn[s], tpt[s] = d_pn[c, i], d_pt[c, i] if friction else zero
        ix, iy = impulse(p_n, p_t, nx, ny)
        tix, tiy = _impulse_dot(p_n, p_t, nx, ny, tpn[s], tpt[s], ds[s, DNX], ds[s, DNY])
        t_vel[i, 0] += d_im[i] * ix + r[MI] * tix
        t_vel[i, 1] += d_im[i] * iy + r[MI] * tiy
        t_vel[p, 0] -= d_im[p] * ix + r[MP] * tix
        t_vel[p, 1] -= d_im[p] * iy + r[MP] * tiy
        if friction:
            t_omg[i] -= d_r[i] * p_t * r[II] + r[RI] * tpt[s] * r[II] + r[RI] * p_t * d_ii[i]
            t_omg[p] -= d_r[p] * p_t * r[IP] + r[RP] * tpt[s] * r[IP] + r[RP] * p_t * d_ii[p]

    for e in range(log.shape[0]):
        kind, s = log_at[e, 0], log_at[e, 1]
        g = log[e]
        if kind == 1:
            c, i, p = col_v[s], iv[s, 0], iv[s, 1]
            r = fv[s]
            nx, ny, imn, mn, mt = r[NX], r[NY], r[IMN], r[MN], r[MT]
            ri, rp, mi, mp = r[RI], r[RP], r[MI], r[MP]
            h = ds[s]
            dnx, dny, dimn = h[DNX], h[DNY], h[DIMN]
            dmn, dmt = -dimn * mn * mn, -h[DIMT] * mt * mt
            dtoi = -h[DTAU] if impact[c, i] != 0 else zero
            dvx, dvy, wi_, wp_, dsx, dsy, p_n, p_t, q_old = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8]
            tdvx, tdvy = t_vel[i, 0] - t_vel[p, 0], t_vel[i, 1] - t_vel[p, 1]
            tpn_old, tpt_old, tq_old = tpn[s], tpt[s], tq[s]
            un = dvx * nx + dvy * ny
            tun = tdvx * nx + tdvy * ny + dvx * dnx + dvy * dny
            big_a = p_n + (r[TN] - un) * mn
            pn_new = max(big_a, zero)
            tpn_new = max_slope(big_a, zero, zero, half, one) * (tpn_old + (h[DTN] - tun) * mn + (r[TN] - un) * dmn)
            pt_new, tpt_new = p_t, tpt_old
            if friction:
                ut = (dvx * -ny + dvy * nx) - (ri * wi_ + rp * wp_)
                tut = ((-tdvx * ny - dvx * dny + tdvy * nx + dvy * dnx)
                       - (d_r[i] * wi_ + ri * t_omg[i] + d_r[p] * wp_ + rp * t_omg[p]))
                bound = mu * pn_new
                big_b = p_t + (r[TT] - ut) * mt
                m1 = max(big_b, -bound)
                pt_new = min(m1, bound)
                tpt_new = _clip_dot(tpt_old + (h[DTT] - tut) * mt + (r[TT] - ut) * dmt,
                                    d_mu * pn_new + mu * tpn_new, big_b, m1, bound, zero, half, one)
            dpn, dpt = pn_new - p_n, pt_new - p_t
            tdpn, tdpt = tpn_new - tpn_old, tpt_new - tpt_old
            big_g = (r[GAP] + half_dt * (r[UN0] + un + imn * dpn)) + r[TOI] * imn * pn_new
            tg = (h[DGAP] + half_dt * (h[DUN] + tun + dimn * dpn + imn * tdpn)
                  + dtoi * imn * pn_new + r[TOI] * (dimn * pn_new + imn * tpn_new))
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            tsplit = _split_dot(tg, big_g, relax, inv_dt, zero, half, one)
            sn = dsx * nx + dsy * ny
            tsn = (t_vs[i, 0] - t_vs[p, 0]) * nx + (t_vs[i, 1] - t_vs[p, 1]) * ny + dsx * dnx + dsy * dny
            big_q = q_old + (split - sn) * mn
            dq = max(big_q, zero) - q_old
            tq_new = max_slope(big_q, zero, zero, half, one) * (tq_old + (tsplit - tsn) * mn + (split - sn) * dmn)
            tdq = tq_new - tq_old
            t_vs[i, 0] += (tdq * mi + dq * d_im[i]) * nx + dq * mi * dnx
            t_vs[i, 1] += (tdq * mi + dq * d_im[i]) * ny + dq * mi * dny
            t_vs[p, 0] -= (tdq * mp + dq * d_im[p]) * nx + dq * mp * dnx
            t_vs[p, 1] -= (tdq * mp + dq * d_im[p]) * ny + dq * mp * dny
            ix, iy = impulse(dpn, dpt, nx, ny)
            tix, tiy = _impulse_dot(dpn, dpt, nx, ny, tdpn, tdpt, dnx, dny)
            if friction:
                t_omg[i] -= d_r[i] * dpt * r[II] + ri * tdpt * r[II] + ri * dpt * d_ii[i]
                t_omg[p] -= d_r[p] * dpt * r[IP] + rp * tdpt * r[IP] + rp * dpt * d_ii[p]
            t_vel[i, 0] += d_im[i] * ix + mi * tix
            t_vel[i, 1] += d_im[i] * iy + mi * tiy
            t_vel[p, 0] -= d_im[p] * ix + mp * tix
            t_vel[p, 1] -= d_im[p] * iy + mp * tiy
            tpn[s], tpt[s], tq[s] = tpn_new, tpt_new, tq_new
        elif kind == 3:
            # a waiting pair's first visit: P_n, P_t = 0 -> 0 with zero slope, so the update
            # takes back only its warm start's tangent (dpn = -P_n, dpt = -P_t)
            i, p = iv[s, 0], iv[s, 1]
            r = fv[s]
            nx, ny = r[NX], r[NY]
            tdpn = -tpn[s]
            tdpt = -tpt[s] if friction else zero
            tix, tiy = tdpn * nx - tdpt * ny, tdpn * ny + tdpt * nx
            t_vel[i, 0] += r[MI] * tix
            t_vel[i, 1] += r[MI] * tiy
            t_vel[p, 0] -= r[MP] * tix
            t_vel[p, 1] -= r[MP] * tiy
            if friction:
                t_omg[i] -= r[RI] * tdpt * r[II]
                t_omg[p] -= r[RP] * tdpt * r[IP]
                tpt[s] = zero
            tpn[s] = zero
            tq[s] = zero
        elif kind == 2:
            i, p = io[s, 0], io[s, 1]
            r, h = fo[s], ds[mv + s]
            nx, ny, mn = r[0], r[1], r[4]
            dnx, dny, dmn = h[DNX], h[DNY], -h[DIMN] * r[4] * r[4]
            dvx, dvy, dsx, dsy, q_old = g[0], g[1], g[2], g[3], g[4]
            un = dvx * nx + dvy * ny
            tun = (t_vel[i, 0] - t_vel[p, 0]) * nx + (t_vel[i, 1] - t_vel[p, 1]) * ny + dvx * dnx + dvy * dny
            big_g = r[2] + half_dt * (r[3] + un)
            tg = h[DGAP] + half_dt * (h[DUN] + tun)
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            tsplit = _split_dot(tg, big_g, relax, inv_dt, zero, half, one)
            sn = dsx * nx + dsy * ny
            tsn = (t_vs[i, 0] - t_vs[p, 0]) * nx + (t_vs[i, 1] - t_vs[p, 1]) * ny + dsx * dnx + dsy * dny
            big_q = q_old + (split - sn) * mn
            dq = max(big_q, zero) - q_old
            tq_old = tqo[s]
            tq_new = max_slope(big_q, zero, zero, half, one) * (tq_old + (tsplit - tsn) * mn + (split - sn) * dmn)
            tdq = tq_new - tq_old
            mi, mp = inv_m[i], inv_m[p]
            t_vs[i, 0] += (tdq * mi + dq * d_im[i]) * nx + dq * mi * dnx
            t_vs[i, 1] += (tdq * mi + dq * d_im[i]) * ny + dq * mi * dny
            t_vs[p, 0] -= (tdq * mp + dq * d_im[p]) * nx + dq * mp * dnx
            t_vs[p, 1] -= (tdq * mp + dq * d_im[p]) * ny + dq * mp * dny
            tqo[s] = tq_new
        else:
            j, i = wj[s], wi[s]
            nx, ny = w_n[j, i, 0], w_n[j, i, 1]
            dnx, dny = d_wn[j, i, 0], d_wn[j, i, 1]
            imn, imt, rr, mi, ii = w_inv_mn[j, i], w_inv_mt[j, i], radius[i], inv_m[i], inv_i[i]
            dimn, dimt = d_wimn[j, i], d_wimt[j, i]
            ok = w_valid[j, i] != 0
            vx, vy, wi_, vsx, vsy, p_n, p_t, q_old = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7]
            tvx, tvy = t_vel[i, 0], t_vel[i, 1]
            tpn_old, tpt_old, tq_old = twn[s], twt[s], tqw[s]
            un = vx * nx + vy * ny
            tun = tvx * nx + tvy * ny + vx * dnx + vy * dny
            big_a = p_n + (w_tn[j, i] - un) / imn
            pn_new = max(big_a, zero)
            tpn_new = max_slope(big_a, zero, zero, half, one) * (
                tpn_old + (d_wtn[j, i] - tun) / imn - (w_tn[j, i] - un) * dimn / (imn * imn))
            pt_new, tpt_new = p_t, tpt_old
            if friction:
                ut = (vx * -ny + vy * nx) - rr * wi_
                tut = (-tvx * ny - vx * dny + tvy * nx + vy * dnx) - (d_r[i] * wi_ + rr * t_omg[i])
                bound = mu_w * pn_new
                big_b = p_t + (w_tt[j, i] - ut) / imt
                m1 = max(big_b, -bound)
                pt_new = min(m1, bound) if ok else zero
                tpt_new = _clip_dot(tpt_old + (d_wtt[j, i] - tut) / imt - (w_tt[j, i] - ut) * dimt / (imt * imt),
                                    d_muw * pn_new + mu_w * tpn_new, big_b, m1, bound, zero, half,
                                    one) if ok else zero
            if not ok:
                pn_new = tpn_new = zero
            dpn, dpt = pn_new - p_n, pt_new - p_t
            tdpn, tdpt = tpn_new - tpn_old, tpt_new - tpt_old
            toi = (half_dt - w_tau[j, i]) if w_impact[j, i] != 0 else zero
            dtoi = -d_wtau[j, i] if w_impact[j, i] != 0 else zero
            big_g = (w_gap[j, i] + half_dt * (w_un0[j, i] + un + imn * dpn)) + toi * imn * pn_new
            tg = (d_wgap[j, i] + half_dt * (d_wun0[j, i] + tun + dimn * dpn + imn * tdpn)
                  + dtoi * imn * pn_new + toi * (dimn * pn_new + imn * tpn_new))
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            tsplit = _split_dot(tg, big_g, relax, inv_dt, zero, half, one)
            sn = vsx * nx + vsy * ny
            tsn = t_vs[i, 0] * nx + t_vs[i, 1] * ny + vsx * dnx + vsy * dny
            big_q = q_old + (split - sn) / imn
            dq = max(big_q, zero) - q_old
            tq_new = max_slope(big_q, zero, zero, half, one) * (tq_old + (tsplit - tsn) / imn
                                                         - (split - sn) * dimn / (imn * imn))
            tdq = tq_new - tq_old
            t_vs[i, 0] += (tdq * mi + dq * d_im[i]) * nx + dq * mi * dnx
            t_vs[i, 1] += (tdq * mi + dq * d_im[i]) * ny + dq * mi * dny
            ix, iy = impulse(dpn, dpt, nx, ny)
            tix, tiy = _impulse_dot(dpn, dpt, nx, ny, tdpn, tdpt, dnx, dny)
            if friction:
                t_omg[i] -= d_r[i] * dpt * ii + rr * tdpt * ii + rr * dpt * d_ii[i]
            t_vel[i, 0] += d_im[i] * ix + mi * tix
            t_vel[i, 1] += d_im[i] * iy + mi * tiy
            twn[s], twt[s], tqw[s] = tpn_new, tpt_new, tq_new

    _finish_dot(fv, iv, col_v, v_end, wj, wi, impact, wpn, wpt, w_n, w_impact, w_tau, inv_m, half_dt, zero,
                tpn, tpt, twn, twt, d_wpt, ds, d_wn, d_wtau, d_im, t_pn, t_pt, t_wpn, t_wpt, t_shift, friction)


@njit(cache=True, error_model="numpy")
def _finish_dot(fv, iv, col_v, v_end, wj, wi, impact, wpn, wpt, w_n, w_impact, w_tau, inv_m, half_dt, zero,
                tpn, tpt, twn, twt, d_wpt, ds, d_wn, d_wtau, d_im, t_pn, t_pt, t_wpn, t_wpt, t_shift, friction):
    """``tangent``'s end (``_loop._finish``): the listed slots' impulse tangents into both
    of a pair's slots (the others' are zero: their impulses do not depend on the
    operands), and the tangent of the impacts' shift."""
    t_pn[:] = 0
    t_pt[:] = 0
    t_wpn[:] = 0
    if friction:
        t_wpt[:] = 0
    else:                                      # the walls' tangential impulses pass through untouched
        t_wpt[:] = d_wpt
    t_shift[:] = 0
    for s in range(fv.shape[0]):
        c, i, p = col_v[s], iv[s, 0], iv[s, 1]
        t_pn[c, i] = t_pn[c, p] = tpn[s]
        if friction:
            t_pt[c, i] = t_pt[c, p] = tpt[s]
        if impact[c, i] != 0:
            r = fv[s]
            toi, dtoi = r[TOI], -ds[s, DTAU]
            ix, iy = impulse(r[PN], r[PT], r[NX], r[NY])
            tix, tiy = _impulse_dot(r[PN], r[PT], r[NX], r[NY], tpn[s], tpt[s], ds[s, DNX], ds[s, DNY])
            t_shift[i, 0] += (d_im[i] * toi + r[MI] * dtoi) * ix + r[MI] * toi * tix
            t_shift[i, 1] += (d_im[i] * toi + r[MI] * dtoi) * iy + r[MI] * toi * tiy
            t_shift[p, 0] -= (d_im[p] * toi + r[MP] * dtoi) * ix + r[MP] * toi * tix
            t_shift[p, 1] -= (d_im[p] * toi + r[MP] * dtoi) * iy + r[MP] * toi * tiy
    for s in range(wj.shape[0]):
        j, i = wj[s], wi[s]
        t_wpn[j, i] = twn[s]
        if friction:
            t_wpt[j, i] = twt[s]
        if w_impact[j, i] != 0:
            toi, dtoi = half_dt - w_tau[j, i], -d_wtau[j, i]
            p_n, p_t, nx, ny = wpn[j, i], wpt[j, i], w_n[j, i, 0], w_n[j, i, 1]
            ix, iy = impulse(p_n, p_t, nx, ny)
            tix, tiy = _impulse_dot(p_n, p_t, nx, ny, twn[s], twt[s], d_wn[j, i, 0], d_wn[j, i, 1])
            t_shift[i, 0] += (d_im[i] * toi + inv_m[i] * dtoi) * ix + inv_m[i] * toi * tix
            t_shift[i, 1] += (d_im[i] * toi + inv_m[i] * dtoi) * iy + inv_m[i] * toi * tiy


@njit(cache=True)
def _member(args, rets, like, b, n_p, n_col, n_wall):
    """Member b of the batch."""
    tangent(*at_operands(args, b, like, n_p, n_col, n_wall), *at_floats(args, N_ARGS_AT, b, like, n_p, n_col, n_wall),
            *results_at(rets, 0, b, like, n_p, n_col, n_wall))


@njit(cache=True)
def _run(args, rets, like):
    """Every member of the batch, one after another."""
    nb, n_p, n_col, n_wall = sizes(args)
    for b in range(nb):
        _member(args, rets, like, b, n_p, n_col, n_wall)


@njit(cache=True, parallel=True)
def _run_threads(args, rets, like):
    """Every member of the batch, shared out over numba's threads (as ``_loop._run_threads``)."""
    nb, n_p, n_col, n_wall = sizes(args)
    for b in prange(nb):
        _member(args, rets, like, b, n_p, n_col, n_wall)


@njit(cache=True)
def _handle(frame, like):
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run(carray(pointer(args, I64), N_JVP_ARGS), carray(pointer(rets, I64), N_JVP_RETS), like)
    return 0


@njit(cache=True)
def _handle_threads(frame, like):
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run_threads(carray(pointer(args, I64), N_JVP_ARGS), carray(pointer(rets, I64), N_JVP_RETS), like)
    return 0


def make_handler(dtype, threads=False):
    """The XLA_FFI_Handler of the tangent sweeps for arrays of ``dtype``, compiled on the
    first forward-mode derivative in that precision (numba caches it); with ``threads``
    the one of batched calls (as in ``_loop``: one function per variant, numba caches no
    closure)."""
    if threads:
        start_threads()
        if dtype == "float32":
            @cfunc(SIGNATURE, cache=True)
            def jvp_float32_threads(frame):
                return _handle_threads(frame, F32)
            return jvp_float32_threads

        @cfunc(SIGNATURE, cache=True)
        def jvp_float64_threads(frame):
            return _handle_threads(frame, F64)
        return jvp_float64_threads
    if dtype == "float32":
        @cfunc(SIGNATURE, cache=True)
        def jvp_float32(frame):
            return _handle(frame, F32)
        return jvp_float32

    @cfunc(SIGNATURE, cache=True)
    def jvp_float64(frame):
        return _handle(frame, F64)
    return jvp_float64

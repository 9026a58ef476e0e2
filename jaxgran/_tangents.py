"""The tangent sweeps: the Jacobian-vector product of ``_loop.solve`` (numba), and the
XLA FFI handler that calls it (``_native`` lowers the sweeps' tangent map to it, so that
forward mode -- ``jax.jvp``, ``jax.jacfwd``, ``jaxgran.sensitivity(mode="forward")`` --
runs through the compiled loop instead of the JVP of the vectorised passes).

``tangent`` replays the step's sweeps with ``record`` (as ``_adjoint.adjoint`` does) and
walks the log forwards, carrying each update's tangent: the same piecewise-linear maps as
``_solver._pass``, with JAX's convention at a tie of ``max``/``min`` (half to each side),
so that it equals forward mode through the vectorised passes to round-off, and its
transpose is ``_adjoint.adjoint`` (the tests compare both).  Cost: a replayed solve and
one walk of the log, with no tape kept between steps.  The residual is a diagnostic: its
tangent is taken as zero.
"""

import numpy as np
from numba import carray, cfunc, njit, prange

from ._loop import (F32, F64, GAP, I64, IMN, MI, MN, MP, MT, N_ARGS, NX, NY, PN, PT, RI, RP, II, IP, SIGNATURE, TN,
                    TOI, TT, UN0, floats_at, frame_buffers, impulse, max_slope, operands, pointer, replay, results_at,
                    sizes, start_threads, state_at)

__all__ = ["tangent", "make_handler", "N_JVP_ARGS", "N_JVP_RETS"]

N_JVP_ARGS, N_JVP_RETS = N_ARGS + 27, 8
"""Operands: the forward call's, then the tangents of its floating operands in their order
(``floats`` of ``_native.kernel_operands``).  Results: the tangents of its results vel, omega,
v_split, pn, pt, wall_pn, wall_pt, shift."""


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
def tangent(vel0, omg0, pn0, pt0, wpn0, wpt0, partner, valid, near, n, gap, radius, inv_mn, inv_mt, tn, tt, impact,
            tau, un0, w_valid, w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0,
            inv_m, inv_i, mu, mu_w, consts, sweeps, friction,
            d_vel, d_omg, d_pn, d_pt, d_wpn, d_wpt, d_n, d_gap, d_r, d_imn, d_imt, d_tn, d_tt, d_tau, d_un0,
            d_wn, d_wgap, d_wimn, d_wimt, d_wtn, d_wtt, d_wtau, d_wun0, d_im, d_ii, d_mu, d_muw,
            t_vel, t_omg, t_vs, t_pn, t_pt, t_wpn, t_wpt, t_shift):
    """One member: from the tangents ``d_*`` of ``solve``'s floating operands (in its
    order; those of mu and mu_wall arrays of one), the tangents ``t_*`` of its results
    (velocities, spins, split velocities, pair and wall impulses, the impacts' shift)."""
    zero, half_dt, relax, inv_dt, half, one = consts[0], consts[1], consts[3], consts[6], consts[7], consts[8]
    n_col, n_p = partner.shape
    fv, iv, fo, io, wj, wi, v_end, n_end, log, log_at, wpn, wpt = replay(
        vel0, omg0, pn0, pt0, wpn0, wpt0, partner, valid, near, n, gap, radius, inv_mn, inv_mt, tn, tt, impact, tau,
        un0, w_valid, w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu,
        mu_w, consts, sweeps, friction)
    d_mu, d_muw = d_mu[0], d_muw[0]
    mv, mo, mw = fv.shape[0], fo.shape[0], wj.shape[0]
    dtype = vel0.dtype
    col_v, col_o = np.empty(mv, np.int32), np.empty(mo, np.int32)
    for c in range(n_col):
        col_v[v_end[c]:v_end[c + 1]] = c
        col_o[n_end[c]:n_end[c + 1]] = c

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
        p_n, p_t, nx, ny = pn0[c, i], pt0[c, i], r[NX], r[NY]
        tpn[s], tpt[s] = d_pn[c, i], d_pt[c, i]
        ix, iy = impulse(p_n, p_t, nx, ny)
        tix, tiy = _impulse_dot(p_n, p_t, nx, ny, tpn[s], tpt[s], d_n[c, i, 0], d_n[c, i, 1])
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
            dnx, dny, dimn = d_n[c, i, 0], d_n[c, i, 1], d_imn[c, i]
            dmn, dmt = -dimn * mn * mn, -d_imt[c, i] * mt * mt
            dtoi = -d_tau[c, i] if impact[c, i] != 0 else zero
            dvx, dvy, wi_, wp_, dsx, dsy, p_n, p_t, q_old = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8]
            tdvx, tdvy = t_vel[i, 0] - t_vel[p, 0], t_vel[i, 1] - t_vel[p, 1]
            tpn_old, tpt_old, tq_old = tpn[s], tpt[s], tq[s]
            un = dvx * nx + dvy * ny
            tun = tdvx * nx + tdvy * ny + dvx * dnx + dvy * dny
            big_a = p_n + (r[TN] - un) * mn
            pn_new = max(big_a, zero)
            tpn_new = max_slope(big_a, zero, zero, half, one) * (tpn_old + (d_tn[c, i] - tun) * mn + (r[TN] - un) * dmn)
            pt_new, tpt_new = p_t, tpt_old
            if friction:
                ut = (dvx * -ny + dvy * nx) - (ri * wi_ + rp * wp_)
                tut = ((-tdvx * ny - dvx * dny + tdvy * nx + dvy * dnx)
                       - (d_r[i] * wi_ + ri * t_omg[i] + d_r[p] * wp_ + rp * t_omg[p]))
                bound = mu * pn_new
                big_b = p_t + (r[TT] - ut) * mt
                m1 = max(big_b, -bound)
                pt_new = min(m1, bound)
                tpt_new = _clip_dot(tpt_old + (d_tt[c, i] - tut) * mt + (r[TT] - ut) * dmt,
                                    d_mu * pn_new + mu * tpn_new, big_b, m1, bound, zero, half, one)
            dpn, dpt = pn_new - p_n, pt_new - p_t
            tdpn, tdpt = tpn_new - tpn_old, tpt_new - tpt_old
            big_g = (r[GAP] + half_dt * (r[UN0] + un + imn * dpn)) + r[TOI] * imn * pn_new
            tg = (d_gap[c, i] + half_dt * (d_un0[c, i] + tun + dimn * dpn + imn * tdpn)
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
            c, i, p = col_o[s], io[s, 0], io[s, 1]
            r = fo[s]
            nx, ny, mn = r[0], r[1], r[4]
            dnx, dny, dmn = d_n[c, i, 0], d_n[c, i, 1], -d_imn[c, i] * r[4] * r[4]
            dvx, dvy, dsx, dsy, q_old = g[0], g[1], g[2], g[3], g[4]
            un = dvx * nx + dvy * ny
            tun = (t_vel[i, 0] - t_vel[p, 0]) * nx + (t_vel[i, 1] - t_vel[p, 1]) * ny + dvx * dnx + dvy * dny
            big_g = r[2] + half_dt * (r[3] + un)
            tg = d_gap[c, i] + half_dt * (d_un0[c, i] + tun)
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
                tpn, tpt, twn, twt, d_pt, d_wpt, d_n, d_tau, d_wn, d_wtau, d_im, t_pn, t_pt, t_wpn, t_wpt, t_shift,
                friction)


@njit(cache=True, error_model="numpy")
def _finish_dot(fv, iv, col_v, v_end, wj, wi, impact, wpn, wpt, w_n, w_impact, w_tau, inv_m, half_dt, zero,
                tpn, tpt, twn, twt, d_pt, d_wpt, d_n, d_tau, d_wn, d_wtau, d_im, t_pn, t_pt, t_wpn, t_wpt, t_shift,
                friction):
    """``tangent``'s end (``_loop._finish``): the listed slots' impulse tangents into both
    of a pair's slots (the others' are zero: their impulses do not depend on the
    operands), and the tangent of the impacts' shift."""
    t_pn[:] = 0
    t_wpn[:] = 0
    if friction:
        t_pt[:] = 0
        t_wpt[:] = 0
    else:                                      # the tangential impulses pass through untouched
        t_pt[:] = d_pt
        t_wpt[:] = d_wpt
    t_shift[:] = 0
    for s in range(fv.shape[0]):
        c, i, p = col_v[s], iv[s, 0], iv[s, 1]
        t_pn[c, i] = t_pn[c, p] = tpn[s]
        if friction:
            t_pt[c, i] = t_pt[c, p] = tpt[s]
        if impact[c, i] != 0:
            r = fv[s]
            toi, dtoi = r[TOI], -d_tau[c, i]
            ix, iy = impulse(r[PN], r[PT], r[NX], r[NY])
            tix, tiy = _impulse_dot(r[PN], r[PT], r[NX], r[NY], tpn[s], tpt[s], d_n[c, i, 0], d_n[c, i, 1])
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
    tangent(*state_at(args, b, like, n_p, n_col, n_wall), *operands(args, b, like, n_p, n_col, n_wall),
            *floats_at(args, N_ARGS, b, like, n_p, n_col, n_wall), *results_at(rets, 0, b, like, n_p, n_col, n_wall))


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

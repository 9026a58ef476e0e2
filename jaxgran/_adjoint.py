"""The reverse sweeps: the vector-Jacobian product of ``_loop.solve_at`` (numba), and the
XLA FFI handler that calls it (``_native`` binds it as the transpose of the sweeps'
tangent map).

``adjoint`` replays the step's sweeps with ``record`` (the log holds what each contact
update started from), then walks the log backwards, each update's local derivative
taken by hand: the same piecewise-linear maps as ``_solver._pass`` (Signorini, the
Coulomb clip, the overlap correction's projections), with JAX's convention at a tie of
``max``/``min`` (half to each side), so that the result equals reverse mode through the
vectorised passes to round-off (the tests compare them); the listed slots' cotangents
then pass to the positions, velocities and parameters they are made of (``slots_back``,
the transpose of ``_tangents.slots_dot``), only for the slots the sweeps changed.  Its
cost is about two forward solves of the listed contacts.  The residual is a diagnostic:
its derivative is taken as zero.
"""

import numpy as np
from numba import carray, cfunc, njit, prange

from ._loop import (F32, F64, GAP, I64, II, IMN, IP, MI, MN, MP, MT, N_ARGS_AT, NX, NY, PN, PT, RI, RP,
                    SIGNATURE, TN, TOI, TT, UN0, at_floats, at_operands, frame_buffers, impulse, max_slope, pointer,
                    replay_at, results_at, sizes, start_threads)
from ._native import AT_FLOATS
from ._tangents import DGAP, DIMN, DIMT, DNX, DNY, DTAU, DTN, DTT, DUN, pair_parts, slot_rows

__all__ = ["adjoint", "slots_back", "make_handler", "N_VJP_ARGS", "N_VJP_RETS"]

N_VJP_ARGS, N_VJP_RETS = N_ARGS_AT + 8, len(AT_FLOATS)
"""Operands: the step's call's (``_native._at_operands``), then the cotangents of its results
vel, omega, v_split, pn, pt, wall_pn, wall_pt, shift.  Results: the cotangents of its
floating operands ``AT_FLOATS``."""

# columns of a listed pair's derivative accumulator
_GX, _GY, _GIMN, _GMN, _GMT, _GTN, _GTT, _GGAP, _GUN0, _GTOI, _GRI, _GRP, _GMI, _GMP, _GII, _GIP = range(16)


@njit(inline="always")
def _opposite(a, i, p, x, y):
    """Adds (x, y) to row i of ``a`` and takes it from row p: a pair's two ends."""
    a[i, 0] += x
    a[i, 1] += y
    a[p, 0] -= x
    a[p, 1] -= y


@njit(inline="always")
def _impulse_back(p_n, p_t, nx, ny, bx, by, h, apn, apt, s, friction):
    """From the cotangent (bx, by) of a pair's impulse P_n n + P_t t: those of P_n, P_t
    (none without friction: no tangential impulse is taken) and of n (``h``)."""
    apn[s] += bx * nx + by * ny
    if friction:
        apt[s] += -bx * ny + by * nx
    h[_GX] += p_n * bx + p_t * by
    h[_GY] += p_n * by - p_t * bx


@njit(inline="always")
def _wall_impulse_back(p_n, p_t, nx, ny, bx, by, a_wpn, a_wpt, a_wn, j, i):
    """From the cotangent (bx, by) of a wall's impulse P_n n + P_t t: those of P_n, P_t and n."""
    a_wpn[j, i] += bx * nx + by * ny
    a_wpt[j, i] += -bx * ny + by * nx
    a_wn[j, i, 0] += p_n * bx + p_t * by
    a_wn[j, i, 1] += p_n * by - p_t * bx


@njit(inline="always")
def _clip_back(a_out, big_b, m1, bound, zero, half, one):
    """(a_B, a_bound): the cotangents of B and of the bound from a_out, that of
    min(max(B, -bound), bound) (``jnp.clip``; m1 = max(B, -bound))."""
    w1 = max_slope(bound, m1, zero, half, one)
    w2 = max_slope(big_b, -bound, zero, half, one)
    am1 = a_out * w1
    return am1 * w2, a_out * (one - w1) - am1 * (one - w2)


@njit(inline="always")
def _split_back(a_split, big_g, relax, inv_dt, zero, half, one):
    """The cotangent of the predicted end gap G from that of the correction's target
    -(max(G, 0) + relax min(G, 0)) / dt."""
    slope = max_slope(big_g, zero, zero, half, one) + relax * max_slope(zero, big_g, zero, half, one)
    return -a_split * inv_dt * slope


@njit(cache=True, error_model="numpy")
def adjoint(vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap,
            w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps,
            friction, c_vel, c_omg, c_vs, c_pn, c_pt, c_wpn, c_wpt, c_shift,
            a_vel, a_omg, a_pn, a_pt, a_wpn, a_wpt, a_x, a_lo, a_v, a_r, a_im, a_ii, a_eps, a_beta0, a_mu, a_muw,
            a_wn, a_wgap, a_wimn, a_wimt, a_wtn, a_wtt, a_wtau, a_wun0):
    """One member: from the cotangents ``c_*`` of ``_loop.solve_at``'s results (velocities,
    spins, split velocities, pair and wall impulses, the impacts' shift), the cotangents
    ``a_*`` of its floating operands, in the order of ``_native.AT_FLOATS``: the listed
    slots' own pass to the positions, velocities and parameters they are made of
    (``slots_back``)."""
    for a in (a_pn, a_pt, a_wpn, a_wpt, a_wgap, a_wimn, a_wimt, a_wtn, a_wtt, a_wtau, a_wun0):
        a[:] = 0
    for a1 in (a_r, a_im, a_ii):
        a1[:] = 0
    a_wn[:] = 0
    zero, half_dt, relax, inv_dt, half, one = consts[0], consts[1], consts[3], consts[6], consts[7], consts[8]
    n_col, n_p = partner.shape
    fv, iv, fo, io, wj, wi, v_end, n_end, log, log_at, wpn, wpt, impact = replay_at(
        vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap,
        w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps, friction)
    mv, mo, mw = fv.shape[0], fo.shape[0], wj.shape[0]
    dtype = vel0.dtype

    # the cotangents of the state as the sweeps leave it: velocities, spins, split
    # velocities, each listed slot's impulses and correction (a pair's two slots are one)
    a_vel[:] = c_vel
    a_omg[:] = c_omg
    a_vs = c_vs.copy()
    apn, apt, aq = np.zeros(mv, dtype), np.zeros(mv, dtype), np.zeros(mv, dtype)
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            apn[s] = c_pn[c, i] + c_pn[c, p]
            if friction:
                apt[s] = c_pt[c, i] + c_pt[c, p]
    if not friction:                         # the walls' tangential impulses pass through untouched
        a_wpt[:] = c_wpt
    for s in range(mw):
        j, i = wj[s], wi[s]
        a_wpn[j, i] = c_wpn[j, i]
        if friction:
            a_wpt[j, i] = c_wpt[j, i]
    aqw, aqo = np.zeros(mw, dtype), np.zeros(mo, dtype)
    ga = np.zeros((mv, 16), dtype)
    go = np.zeros((mo, 5), dtype)            # nx, ny, gap, un0, 1/W_n
    amu = amuw = zero
    _shift_back(fv, iv, v_end, wj, wi, impact, c_shift, apn, apt, ga, wpn, wpt, w_n, w_impact, w_tau,
                inv_m, half_dt, a_wpn, a_wpt, a_wn, a_wtau, a_im, friction)

    for e in range(log.shape[0] - 1, -1, -1):
        kind, s = log_at[e, 0], log_at[e, 1]
        g = log[e]
        if kind == 1:
            i, p = iv[s, 0], iv[s, 1]
            r = fv[s]
            h = ga[s]
            nx, ny, imn, mn, mt = r[NX], r[NY], r[IMN], r[MN], r[MT]
            ri, rp, mi, mp = r[RI], r[RP], r[MI], r[MP]
            dvx, dvy, wi_, wp_, dsx, dsy, p_n, p_t, q_old = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8]
            # the update again, forwards
            un = dvx * nx + dvy * ny
            big_a = p_n + (r[TN] - un) * mn
            pn_new = max(big_a, zero)
            pt_new = p_t
            ut = big_b = m1 = bound = zero
            if friction:
                ut = (dvx * -ny + dvy * nx) - (ri * wi_ + rp * wp_)
                bound = mu * pn_new
                big_b = p_t + (r[TT] - ut) * mt
                m1 = max(big_b, -bound)
                pt_new = min(m1, bound)
            dpn, dpt = pn_new - p_n, pt_new - p_t
            big_g = (r[GAP] + half_dt * (r[UN0] + un + imn * dpn)) + r[TOI] * imn * pn_new
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            sn = dsx * nx + dsy * ny
            big_q = q_old + (split - sn) * mn
            dq = max(big_q, zero) - q_old
            ix, iy = dpn * nx - dpt * ny, dpn * ny + dpt * nx
            # and backwards: velocities (vel_i += m_i I, vel_p -= m_p I)
            avix, aviy, avpx, avpy = a_vel[i, 0], a_vel[i, 1], a_vel[p, 0], a_vel[p, 1]
            aix, aiy = mi * avix - mp * avpx, mi * aviy - mp * avpy
            h[_GMI] += avix * ix + aviy * iy
            h[_GMP] -= avpx * ix + avpy * iy
            adpt = zero
            if friction:                     # spins
                aoi, aop = a_omg[i], a_omg[p]
                adpt = -ri * r[II] * aoi - rp * r[IP] * aop
                h[_GRI] -= dpt * r[II] * aoi
                h[_GII] -= ri * dpt * aoi
                h[_GRP] -= dpt * r[IP] * aop
                h[_GIP] -= rp * dpt * aop
            adpn = aix * nx + aiy * ny       # I = dpn n + dpt t
            adpt += -aix * ny + aiy * nx
            h[_GX] += aix * dpn + aiy * dpt
            h[_GY] += -aix * dpt + aiy * dpn
            asix, asiy, aspx, aspy = a_vs[i, 0], a_vs[i, 1], a_vs[p, 0], a_vs[p, 1]
            si, sp = asix * nx + asiy * ny, aspx * nx + aspy * ny
            adq = mi * si - mp * sp          # split velocities
            h[_GMI] += dq * si
            h[_GMP] -= dq * sp
            h[_GX] += dq * (mi * asix - mp * aspx)
            h[_GY] += dq * (mi * asiy - mp * aspy)
            a_q = (aq[s] + adq) * max_slope(big_q, zero, zero, half, one)
            aq_in = a_q - adq
            asplit, asn = a_q * mn, -a_q * mn
            h[_GMN] += a_q * (split - sn)
            _opposite(a_vs, i, p, asn * nx, asn * ny)
            h[_GX] += asn * dsx
            h[_GY] += asn * dsy
            a_g = _split_back(asplit, big_g, relax, inv_dt, zero, half, one)
            h[_GGAP] += a_g
            h[_GUN0] += half_dt * a_g
            aun = half_dt * a_g
            h[_GIMN] += a_g * (half_dt * dpn + r[TOI] * pn_new)
            adpn += a_g * half_dt * imn
            h[_GTOI] += a_g * imn * pn_new
            apn_new = apn[s] + a_g * r[TOI] * imn + adpn
            apn_in = -adpn
            advx = advy = zero
            if friction:                     # pt_new = min(max(B, -bound), bound)
                ab_, ab = _clip_back(apt[s] + adpt, big_b, m1, bound, zero, half, one)
                apt_in = -adpt
                amu += ab * pn_new
                apn_new += ab * mu
                apt_in += ab_
                h[_GTT] += ab_ * mt
                aut = -ab_ * mt
                h[_GMT] += ab_ * (r[TT] - ut)
                advx, advy = -aut * ny, aut * nx
                h[_GX] += aut * dvy
                h[_GY] -= aut * dvx
                a_omg[i] -= aut * ri
                a_omg[p] -= aut * rp
                h[_GRI] -= aut * wi_
                h[_GRP] -= aut * wp_
                apt[s] = apt_in
            a_a = apn_new * max_slope(big_a, zero, zero, half, one)
            apn[s] = apn_in + a_a
            h[_GTN] += a_a * mn
            aun -= a_a * mn
            h[_GMN] += a_a * (r[TN] - un)
            advx += aun * nx
            advy += aun * ny
            h[_GX] += aun * dvx
            h[_GY] += aun * dvy
            _opposite(a_vel, i, p, advx, advy)
            aq[s] = aq_in
        elif kind == 3:
            # a waiting pair's first visit: P_n, P_t = 0 -> 0 with zero slope, so only its
            # warm start's impulse, taken back by the update (dpn = -P_n, dpt = -P_t), has one
            i, p = iv[s, 0], iv[s, 1]
            r = fv[s]
            nx, ny, mi, mp = r[NX], r[NY], r[MI], r[MP]
            aix, aiy = mi * a_vel[i, 0] - mp * a_vel[p, 0], mi * a_vel[i, 1] - mp * a_vel[p, 1]
            apn[s] = -(aix * nx + aiy * ny)
            if friction:
                apt[s] = r[RI] * r[II] * a_omg[i] + r[RP] * r[IP] * a_omg[p] - (-aix * ny + aiy * nx)
            aq[s] = zero
        elif kind == 2:
            i, p = io[s, 0], io[s, 1]
            r = fo[s]
            h = go[s]
            nx, ny, mn = r[0], r[1], r[4]
            dvx, dvy, dsx, dsy, q_old = g[0], g[1], g[2], g[3], g[4]
            un = dvx * nx + dvy * ny
            big_g = r[2] + half_dt * (r[3] + un)
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            sn = dsx * nx + dsy * ny
            big_q = q_old + (split - sn) * mn
            dq = max(big_q, zero) - q_old
            mi, mp = inv_m[i], inv_m[p]
            asix, asiy, aspx, aspy = a_vs[i, 0], a_vs[i, 1], a_vs[p, 0], a_vs[p, 1]
            si, sp = asix * nx + asiy * ny, aspx * nx + aspy * ny
            adq = mi * si - mp * sp
            a_im[i] += dq * si
            a_im[p] -= dq * sp
            h[0] += dq * (mi * asix - mp * aspx)
            h[1] += dq * (mi * asiy - mp * aspy)
            a_q = (aqo[s] + adq) * max_slope(big_q, zero, zero, half, one)
            aqo[s] = a_q - adq
            asplit, asn = a_q * mn, -a_q * mn
            h[4] += a_q * (split - sn)
            _opposite(a_vs, i, p, asn * nx, asn * ny)
            h[0] += asn * dsx
            h[1] += asn * dsy
            a_g = _split_back(asplit, big_g, relax, inv_dt, zero, half, one)
            h[2] += a_g
            h[3] += half_dt * a_g
            aun = half_dt * a_g
            _opposite(a_vel, i, p, aun * nx, aun * ny)
            h[0] += aun * dvx
            h[1] += aun * dvy
        else:
            j, i = wj[s], wi[s]
            nx, ny = w_n[j, i, 0], w_n[j, i, 1]
            imn, imt, rr, mi, ii = w_inv_mn[j, i], w_inv_mt[j, i], radius[i], inv_m[i], inv_i[i]
            ok = w_valid[j, i] != 0
            vx, vy, wi_, vsx, vsy, p_n, p_t, q_old = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7]
            un = vx * nx + vy * ny
            big_a = p_n + (w_tn[j, i] - un) / imn
            pn_new = max(big_a, zero)
            pt_new = p_t
            ut = big_b = m1 = bound = zero
            if friction:
                ut = (vx * -ny + vy * nx) - rr * wi_
                bound = mu_w * pn_new
                big_b = p_t + (w_tt[j, i] - ut) / imt
                m1 = max(big_b, -bound)
                pt_new = min(m1, bound) if ok else zero
            if not ok:
                pn_new = zero
            dpn, dpt = pn_new - p_n, pt_new - p_t
            toi = (half_dt - w_tau[j, i]) if w_impact[j, i] != 0 else zero
            big_g = (w_gap[j, i] + half_dt * (w_un0[j, i] + un + imn * dpn)) + toi * imn * pn_new
            split = -(max(big_g, zero) + relax * min(big_g, zero)) * inv_dt
            sn = vsx * nx + vsy * ny
            big_q = q_old + (split - sn) / imn
            dq = max(big_q, zero) - q_old
            ix, iy = dpn * nx - dpt * ny, dpn * ny + dpt * nx
            avix, aviy = a_vel[i, 0], a_vel[i, 1]
            aix, aiy = mi * avix, mi * aviy
            a_im[i] += avix * ix + aviy * iy
            adpt = zero
            if friction:
                aoi = a_omg[i]
                adpt = -rr * ii * aoi
                a_r[i] -= dpt * ii * aoi
                a_ii[i] -= rr * dpt * aoi
            adpn = aix * nx + aiy * ny
            adpt += -aix * ny + aiy * nx
            gx, gy = aix * dpn + aiy * dpt, -aix * dpt + aiy * dpn
            asix, asiy = a_vs[i, 0], a_vs[i, 1]
            si = asix * nx + asiy * ny
            adq = mi * si
            a_im[i] += dq * si
            gx += dq * mi * asix
            gy += dq * mi * asiy
            a_q = (aqw[s] + adq) * max_slope(big_q, zero, zero, half, one)
            aqw[s] = a_q - adq
            asplit, asn = a_q / imn, -a_q / imn
            gmn = a_q * (split - sn)
            a_vs[i, 0] += asn * nx
            a_vs[i, 1] += asn * ny
            gx += asn * vsx
            gy += asn * vsy
            a_g = _split_back(asplit, big_g, relax, inv_dt, zero, half, one)
            a_wgap[j, i] += a_g
            a_wun0[j, i] += half_dt * a_g
            aun = half_dt * a_g
            gimn = a_g * (half_dt * dpn + toi * pn_new)
            adpn += a_g * half_dt * imn
            if w_impact[j, i] != 0:
                a_wtau[j, i] -= a_g * imn * pn_new
            apn_new = a_wpn[j, i] + a_g * toi * imn + adpn
            apn_in = -adpn
            avx = avy = zero
            if friction:
                ab_, ab = _clip_back((a_wpt[j, i] + adpt) if ok else zero, big_b, m1, bound, zero, half, one)
                apt_in = -adpt
                amuw += ab * pn_new
                apn_new += ab * mu_w
                apt_in += ab_
                a_wtt[j, i] += ab_ / imt
                aut = -ab_ / imt
                a_wimt[j, i] -= ab_ * (w_tt[j, i] - ut) / (imt * imt)
                avx, avy = -aut * ny, aut * nx
                gx += aut * vy
                gy -= aut * vx
                a_omg[i] -= aut * rr
                a_r[i] -= aut * wi_
                a_wpt[j, i] = apt_in
            if not ok:
                apn_new = zero
            a_a = apn_new * max_slope(big_a, zero, zero, half, one)
            a_wpn[j, i] = apn_in + a_a
            a_wtn[j, i] += a_a / imn
            aun -= a_a / imn
            gmn += a_a * (w_tn[j, i] - un)
            avx += aun * nx
            avy += aun * ny
            gx += aun * vx
            gy += aun * vy
            a_vel[i, 0] += avx
            a_vel[i, 1] += avy
            a_wn[j, i, 0] += gx
            a_wn[j, i, 1] += gy
            a_wimn[j, i] += gimn - gmn / (imn * imn)

    _warm_back(fv, iv, v_end, wj, wi, pn0, pt0, wpn0, wpt0, a_vel, a_omg, apn, apt, ga, w_n, inv_m, inv_i,
               radius, a_wpn, a_wpt, a_wn, a_im, a_r, a_ii, friction, zero)

    _into_slots(fv, iv, v_end, apn, apt, ga, a_pn, a_pt, a_r, a_im, a_ii, friction)
    ends, rows, hit = slot_rows(fv, iv, fo, io, v_end, impact)
    slots_back(ends, rows, hit, _slot_cotangents(fv, fo, ga, go, hit), x, x_lo, v, omg0, radius, eps, beta0, geo[1],
               consts, a_x, a_lo, a_v, a_omg, a_r, a_im, a_eps, a_beta0)
    a_mu[0] = amu
    a_muw[0] = amuw


@njit(cache=True, error_model="numpy")
def _shift_back(fv, iv, v_end, wj, wi, impact, c_shift, apn, apt, ga, wpn, wpt, w_n, w_impact, w_tau, inv_m,
                half_dt, a_wpn, a_wpt, a_wn, a_wtau, a_im, friction):
    """``adjoint``: the cotangents that the impacts' shift gives the impulses the sweeps leave."""
    n_col, mw = v_end.shape[0] - 1, wj.shape[0]
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            if impact[c, iv[s, 0]] != 0:
                i, p = iv[s, 0], iv[s, 1]
                r, h = fv[s], ga[s]
                bx, by = r[MI] * c_shift[i, 0] - r[MP] * c_shift[p, 0], r[MI] * c_shift[i, 1] - r[MP] * c_shift[p, 1]
                _impulse_back(r[PN], r[PT], r[NX], r[NY], r[TOI] * bx, r[TOI] * by, h, apn, apt, s, friction)
                ix, iy = impulse(r[PN], r[PT], r[NX], r[NY])
                h[_GTOI] += bx * ix + by * iy
                h[_GMI] += r[TOI] * (c_shift[i, 0] * ix + c_shift[i, 1] * iy)
                h[_GMP] -= r[TOI] * (c_shift[p, 0] * ix + c_shift[p, 1] * iy)
    for s in range(mw):
        j, i = wj[s], wi[s]
        if w_impact[j, i] != 0:
            toi = half_dt - w_tau[j, i]
            nx, ny, p_n, p_t = w_n[j, i, 0], w_n[j, i, 1], wpn[j, i], wpt[j, i]
            bx, by = toi * inv_m[i] * c_shift[i, 0], toi * inv_m[i] * c_shift[i, 1]
            _wall_impulse_back(p_n, p_t, nx, ny, bx, by, a_wpn, a_wpt, a_wn, j, i)
            ix, iy = impulse(p_n, p_t, nx, ny)
            a_wtau[j, i] -= inv_m[i] * (c_shift[i, 0] * ix + c_shift[i, 1] * iy)
            a_im[i] += toi * (c_shift[i, 0] * ix + c_shift[i, 1] * iy)


@njit(cache=True, error_model="numpy")
def _warm_back(fv, iv, v_end, wj, wi, pn0, pt0, wpn0, wpt0, a_vel, a_omg, apn, apt, ga, w_n, inv_m, inv_i,
               radius, a_wpn, a_wpt, a_wn, a_im, a_r, a_ii, friction, zero):
    """``adjoint``: the warm start's transpose, from the start velocities' cotangents."""
    n_col, mw = v_end.shape[0] - 1, wj.shape[0]
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            r, h = fv[s], ga[s]
            p_n, p_t = pn0[c, i], pt0[c, i] if friction else zero
            bx, by = r[MI] * a_vel[i, 0] - r[MP] * a_vel[p, 0], r[MI] * a_vel[i, 1] - r[MP] * a_vel[p, 1]
            _impulse_back(p_n, p_t, r[NX], r[NY], bx, by, h, apn, apt, s, friction)
            ix, iy = impulse(p_n, p_t, r[NX], r[NY])
            h[_GMI] += a_vel[i, 0] * ix + a_vel[i, 1] * iy
            h[_GMP] -= a_vel[p, 0] * ix + a_vel[p, 1] * iy
            if friction:
                aoi, aop = a_omg[i], a_omg[p]
                apt[s] -= r[RI] * r[II] * aoi + r[RP] * r[IP] * aop
                h[_GRI] -= p_t * r[II] * aoi
                h[_GII] -= r[RI] * p_t * aoi
                h[_GRP] -= p_t * r[IP] * aop
                h[_GIP] -= r[RP] * p_t * aop
    for s in range(mw):
        j, i = wj[s], wi[s]
        nx, ny, p_n, p_t = w_n[j, i, 0], w_n[j, i, 1], wpn0[j, i], wpt0[j, i]
        bx, by = inv_m[i] * a_vel[i, 0], inv_m[i] * a_vel[i, 1]
        _wall_impulse_back(p_n, p_t, nx, ny, bx, by, a_wpn, a_wpt, a_wn, j, i)
        ix, iy = impulse(p_n, p_t, nx, ny)
        a_im[i] += a_vel[i, 0] * ix + a_vel[i, 1] * iy
        if friction:
            a_wpt[j, i] -= radius[i] * inv_i[i] * a_omg[i]
            a_r[i] -= p_t * inv_i[i] * a_omg[i]
            a_ii[i] -= radius[i] * p_t * a_omg[i]


@njit(cache=True, error_model="numpy")
def _into_slots(fv, iv, v_end, apn, apt, ga, a_pn, a_pt, a_r, a_im, a_ii, friction):
    """``adjoint``: the listed pairs' warm starts' cotangents (at the lower end, where the
    loop reads them; none without friction) and their ends' radii and inverse masses."""
    for c in range(v_end.shape[0] - 1):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            h = ga[s]
            a_pn[c, i] = apn[s]
            if friction:
                a_pt[c, i] = apt[s]
            a_r[i] += h[_GRI]
            a_r[p] += h[_GRP]
            a_im[i] += h[_GMI]
            a_im[p] += h[_GMP]
            a_ii[i] += h[_GII]
            a_ii[p] += h[_GIP]


@njit(cache=True, error_model="numpy")
def _slot_cotangents(fv, fo, ga, go, hit):
    """``adjoint``: the listed slots' cotangents (``slot_rows``' order, ``_tangents.DNX`` ...
    columns) from their rows' accumulators."""
    mv, mo = fv.shape[0], fo.shape[0]
    out = np.zeros((mv + mo, 9), fv.dtype)
    for s in range(mv):
        h, r, o = ga[s], fv[s], out[s]
        mn, mt = r[MN], r[MT]
        o[DNX], o[DNY], o[DIMN], o[DIMT] = h[_GX], h[_GY], h[_GIMN] - h[_GMN] * mn * mn, -h[_GMT] * mt * mt
        o[DTN], o[DTT], o[DGAP], o[DUN] = h[_GTN], h[_GTT], h[_GGAP], h[_GUN0]
        if hit[s] != 0:
            o[DTAU] = -h[_GTOI]
    for s in range(mo):
        h, o = go[s], out[mv + s]
        mn = fo[s, 4]
        o[DNX], o[DNY], o[DGAP], o[DUN], o[DIMN] = h[0], h[1], h[2], h[3], -h[4] * mn * mn
    return out


@njit(cache=True, error_model="numpy")
def slots_back(ends, geo, hit, g, x, x_lo, v, omg, radius, eps, beta0, w_t, consts, a_x, a_lo, a_v, a_omg, a_r,
               a_im, a_eps, a_beta0):
    """The transpose of ``_tangents.slots_dot``: the cotangents ``g`` of the listed slots
    into those of the positions (and their low-order part), start velocities, spins,
    radii, 1/m, eps and beta0 (added to ``a_omg``, ``a_r`` and ``a_im``; the others set).
    A slot without a cotangent (one the sweeps never changed) is skipped."""
    zero, dt, half, one = consts[0], consts[2], consts[7], consts[8]
    a_x[:] = zero
    a_lo[:] = zero
    a_v[:] = zero
    a_eps[:] = zero
    a_beta0[:] = zero
    for s in range(ends.shape[0]):
        h = g[s]
        if (h[DNX] == zero and h[DNY] == zero and h[DIMN] == zero and h[DIMT] == zero and h[DTN] == zero
                and h[DTT] == zero and h[DTAU] == zero and h[DGAP] == zero and h[DUN] == zero):
            continue
        i, p = ends[s, 0], ends[s, 1]
        nx, ny, gap, un0, imp = geo[s, 0], geo[s, 1], geo[s, 2], geo[s, 3], hit[s] != 0
        dx, dy, vx, vy, ux, uy, reach, tau, k_a, k_b, k_d, inv, ut, ramp = pair_parts(
            x, x_lo, v, omg, radius, i, p, nx, ny, gap, imp, zero, half, one)
        g_nx, g_ny, g_tn, g_tt = h[DNX], h[DNY], h[DTN], h[DTT]
        g_imn = h[DIMN] + w_t * h[DIMT]
        a_im[i] += g_imn
        a_im[p] += g_imn
        a_beta0[0] -= ut * g_tt
        g_ut = -beta0 * g_tt
        g_un, g_gap = h[DUN], h[DGAP]
        if imp:
            a_eps[0] -= un0 * g_tn
            g_un -= eps * g_tn
        else:
            g_gap -= ramp * g_tn / dt
        # u_t = v_ab.t - (r_i w_i + r_p w_p), t = (-n_y, n_x); u_n = v_ab.n
        g_vx, g_vy = -ny * g_ut + nx * g_un, nx * g_ut + ny * g_un
        g_nx += vy * g_ut + vx * g_un
        g_ny += -vx * g_ut + vy * g_un
        a_omg[i] -= radius[i] * g_ut
        a_omg[p] -= radius[p] * g_ut
        # n = dc / |dc|, dc = d + v_ab tau
        nd = nx * g_nx + ny * g_ny
        g_cx, g_cy = inv * (g_nx - nx * nd), inv * (g_ny - ny * nd)
        g_vx += tau * g_cx
        g_vy += tau * g_cy
        g_tau = h[DTAU] + vx * g_cx + vy * g_cy
        g_dx = g_cx + (k_a * dx + k_b * vx) * g_tau + ux * g_gap
        g_dy = g_cy + (k_a * dy + k_b * vy) * g_tau + uy * g_gap
        g_vx += (k_b * dx + k_d * vx) * g_tau
        g_vy += (k_b * dy + k_d * vy) * g_tau
        g_reach = -k_a * reach * g_tau - g_gap
        a_r[i] += g_reach - omg[i] * g_ut
        a_r[p] += g_reach - omg[p] * g_ut
        a_x[i, 0] += g_dx
        a_x[i, 1] += g_dy
        a_x[p, 0] -= g_dx
        a_x[p, 1] -= g_dy
        a_lo[i, 0] += g_dx
        a_lo[i, 1] += g_dy
        a_lo[p, 0] -= g_dx
        a_lo[p, 1] -= g_dy
        a_v[i, 0] += g_vx
        a_v[i, 1] += g_vy
        a_v[p, 0] -= g_vx
        a_v[p, 1] -= g_vy


@njit(cache=True)
def _member(args, rets, like, b, n_p, n_col, n_wall):
    """Member b of the batch."""
    adjoint(*at_operands(args, b, like, n_p, n_col, n_wall), *results_at(args, N_ARGS_AT, b, like, n_p, n_col, n_wall),
            *at_floats(rets, 0, b, like, n_p, n_col, n_wall))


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
        _run(carray(pointer(args, I64), N_VJP_ARGS), carray(pointer(rets, I64), N_VJP_RETS), like)
    return 0


@njit(cache=True)
def _handle_threads(frame, like):
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run_threads(carray(pointer(args, I64), N_VJP_ARGS), carray(pointer(rets, I64), N_VJP_RETS), like)
    return 0


def make_handler(dtype, threads=False):
    """The XLA_FFI_Handler of the reverse sweeps for arrays of ``dtype``, compiled on the
    first gradient in that precision (numba caches it); with ``threads`` the one of
    batched calls (as in ``_loop``: one function per variant, numba caches no closure)."""
    if threads:
        start_threads()
        if dtype == "float32":
            @cfunc(SIGNATURE, cache=True)
            def vjp_float32_threads(frame):
                return _handle_threads(frame, F32)
            return vjp_float32_threads

        @cfunc(SIGNATURE, cache=True)
        def vjp_float64_threads(frame):
            return _handle_threads(frame, F64)
        return vjp_float64_threads
    if dtype == "float32":
        @cfunc(SIGNATURE, cache=True)
        def vjp_float32(frame):
            return _handle(frame, F32)
        return vjp_float32

    @cfunc(SIGNATURE, cache=True)
    def vjp_float64(frame):
        return _handle(frame, F64)
    return vjp_float64

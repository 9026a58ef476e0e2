"""The Gauss-Seidel sweeps of one step as one compiled loop (numba), and the XLA FFI
handler that calls it (``_native`` binds it into JAX).

The loop makes the updates of ``_solver._pass`` in the arrays' precision (to round-off:
see ``solve``), over the slots that can change anything.  ``make_handler`` compiles the
handler for one precision, or loads it from numba's cache next to this file (cold: about
20 s; cached: 0.6 s).
"""

import numpy as np
from numba import carray, cfunc, njit, types
from numba.core.extending import intrinsic

__all__ = ["solve", "make_handler", "N_ARGS", "N_RETS"]

N_ARGS, N_RETS = 36, 10
"""The FFI call's operands and results, in the order of ``_native._solve``."""


@intrinsic
def _pointer(typingctx, addr, like):
    """The address ``addr`` (int64) as a pointer to elements of the array ``like``'s dtype."""
    sig = types.CPointer(like.dtype)(types.int64, like)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))
    return sig, codegen


_I64, _I32, _U8 = np.empty(0, np.int64), np.empty(0, np.int32), np.empty(0, np.uint8)


@njit(cache=True)
def _buffer(ptrs, k):
    """(data address, dims) of XLA_FFI_Buffer number k of ``ptrs`` (64-bit words: data
    at 3, rank at 4, dims at 5)."""
    b = carray(_pointer(ptrs[k], _I64), 6)
    return b[3], carray(_pointer(b[5], _I64), b[4])


@njit(cache=True)
def _member(ptrs, k, b, size, like):
    """Member b of buffer k (``size`` elements per member) as a flat array of ``like``'s dtype."""
    return carray(_pointer(_buffer(ptrs, k)[0], like), (b + 1) * size)[b * size:(b + 1) * size]


# columns of a listed pair's row: normal, inverse masses W_n, W_t, targets, start gap and
# normal velocity, time-of-impact factor, radii, inverse masses and inertias of both ends,
# then the accumulated impulses and correction
_NX, _NY, _IMN, _IMT, _TN, _TT, _GAP, _UN0, _TOI, _RI, _RP, _MI, _MP, _II, _IP, _PN, _PT, _Q, _MN, _MT = range(20)
_NV = 20


@njit(inline="always")
def wake(i, moved, live, order, n_live, n_end, slot_of):
    """Particle i has moved: its waiting candidates join their colours' live lists."""
    moved[i] = 1
    for c in range(slot_of.shape[0]):
        s = slot_of[c, i]
        if s >= 0 and live[s] == 0:
            live[s] = 1
            order[n_end[c] + n_live[c]] = s
            n_live[c] += 1

@njit(cache=True, error_model="numpy")
def solve(vel, omg, vs, pn, pt, wpn, wpt, partner, valid, near, n, gap, radius, inv_mn, inv_mt, tn, tt, impact,
          tau, un0, w_valid, w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0,
          inv_m, inv_i, mu, mu_w, consts, sweeps, friction, out_res, out_k, out_swept):
    """One member.  ``vel``, ``omg``, ``pn``, ``pt``, ``wpn``, ``wpt`` hold the start
    values and are updated in place; ``vs`` (zeros) receives the split velocity.
    ``consts`` = (0, dt/2, dt, relax, tol, inf, 1/dt) in the arrays' dtype, so that every
    operation stays in that precision, in the order of ``_solver._pass``, except that the
    pairs' and the correction's divisions by W_n, W_t and dt are multiplications by
    reciprocals computed once per step (a division is the longest step of a contact
    update's dependency chain: 1.35 -> 1.08 ms for 20 sweeps in the arch phase; the
    results move by round-off, within the tests' 1e-5)."""
    zero, half_dt, relax, tol, inf, inv_dt = consts[0], consts[1], consts[3], consts[4], consts[5], consts[6]
    n_col, n_p = partner.shape
    n_wall = w_gap.shape[0]
    # the listed slots, colour by colour: pairs once (at their lower end), those of the
    # velocity solve (``valid``) apart from those of the overlap correction alone (a
    # colour is a matching, so the order within it does not matter); walls per particle
    lv = np.empty(n_col * n_p, np.int32)
    ln = np.empty(n_col * n_p, np.int32)
    v_end = np.zeros(n_col + 1, np.int32)
    n_end = np.zeros(n_col + 1, np.int32)
    mv = mn = 0
    for c in range(n_col):
        for i in range(n_p):
            if near[c, i] != 0 and i < partner[c, i]:
                if valid[c, i] != 0:
                    lv[mv] = i
                    mv += 1
                else:
                    ln[mn] = i
                    mn += 1
        v_end[c + 1] = mv
        n_end[c + 1] = mn
    touched = np.zeros(n_p, np.uint8)          # particles with a listed slot (``swept``)
    wj = np.empty(n_wall * n_p, np.int32)
    wi = np.empty(n_wall * n_p, np.int32)
    mw = 0
    for j in range(n_wall):
        for i in range(n_p):
            if w_near[j, i] != 0:
                wj[mw] = j
                wi[mw] = i
                touched[i] = 1
                mw += 1
    qw = np.zeros(mw, vel.dtype)

    # each listed pair's data in one row (the sweeps read them in order, not scattered
    # over (colours, particles) arrays): the velocity solve's and the correction's alone
    fv = np.empty((mv, _NV), vel.dtype)
    iv = np.empty((mv, 2), np.int32)
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i = lv[s]
            p = partner[c, i]
            iv[s, 0], iv[s, 1] = i, p
            touched[i] = touched[p] = 1
            r = fv[s]
            r[_NX], r[_NY], r[_IMN], r[_IMT] = n[c, i, 0], n[c, i, 1], inv_mn[c, i], inv_mt[c, i]
            r[_TN], r[_TT], r[_GAP], r[_UN0] = tn[c, i], tt[c, i], gap[c, i], un0[c, i]
            r[_TOI] = (half_dt - tau[c, i]) if impact[c, i] != 0 else zero
            r[_RI], r[_RP], r[_MI], r[_MP] = radius[i], radius[p], inv_m[i], inv_m[p]
            r[_II], r[_IP], r[_PN], r[_PT], r[_Q] = inv_i[i], inv_i[p], pn[c, i], pt[c, i], zero
            r[_MN], r[_MT] = 1 / inv_mn[c, i], 1 / inv_mt[c, i]
    # A candidate of the overlap correction alone whose two particles still have their
    # start velocities and no split velocity has a fixed predicted gap; if that is open,
    # its pass changes nothing (split <= 0, q stays 0), so it waits, off its colour's
    # list of live slots, until an impulse reaches one of its particles ("moved") --
    # exactly what the full pass would compute.  ``slot_of[c, i]``: particle i's
    # candidate of this kind in colour c (-1: none).
    fo = np.empty((mn, 6), vel.dtype)
    io = np.empty((mn, 2), np.int32)
    moved = np.zeros(n_p, np.uint8)
    live = np.zeros(mn, np.uint8)
    n_live = np.zeros(n_col, np.int32)
    order = np.empty(mn, np.int32)
    slot_of = np.full((n_col, n_p), -1, np.int32)
    for c in range(n_col):
        for s in range(n_end[c], n_end[c + 1]):
            i = ln[s]
            p = partner[c, i]
            io[s, 0], io[s, 1] = i, p
            touched[i] = touched[p] = 1
            slot_of[c, i] = slot_of[c, p] = s
            nx, ny = n[c, i, 0], n[c, i, 1]
            r = fo[s]
            r[0], r[1], r[2], r[3], r[4], r[5] = nx, ny, gap[c, i], un0[c, i], 1 / inv_mn[c, i], zero
            un = (vel[i, 0] - vel[p, 0]) * nx + (vel[i, 1] - vel[p, 1]) * ny
            if gap[c, i] + half_dt * (un0[c, i] + un) < zero:
                live[s] = 1
                order[n_end[c] + n_live[c]] = s
                n_live[c] += 1
    swept = 0
    for i in range(n_p):
        swept += touched[i]

    res = inf
    k = 0
    while k < sweeps and (tol <= zero or res >= tol):
        res = zero
        for s in range(mw):
            j, i = wj[s], wi[s]
            nx, ny = w_n[j, i, 0], w_n[j, i, 1]
            un = vel[i, 0] * nx + vel[i, 1] * ny
            p_n, p_t = wpn[j, i], wpt[j, i]
            imn = w_inv_mn[j, i]
            pn_new = max(p_n + (w_tn[j, i] - un) / imn, zero)
            pt_new = p_t
            if friction:
                ut = (vel[i, 0] * -ny + vel[i, 1] * nx) - radius[i] * omg[i]
                bound = mu_w * pn_new
                pt_new = min(max(p_t + (w_tt[j, i] - ut) / w_inv_mt[j, i], -bound), bound)
                if w_valid[j, i] == 0:
                    pt_new = zero
            if w_valid[j, i] == 0:
                pn_new = zero
            dpn = pn_new - p_n
            toi = (half_dt - w_tau[j, i]) if w_impact[j, i] != 0 else zero
            gap_end = (w_gap[j, i] + half_dt * (w_un0[j, i] + un + imn * dpn)) + toi * imn * pn_new
            split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
            q_old = qw[s]
            q_new = max(q_old + (split - (vs[i, 0] * nx + vs[i, 1] * ny)) / imn, zero)
            qw[s] = q_new
            dq = (q_new - q_old) * inv_m[i]
            vs[i, 0] = vs[i, 0] + dq * nx
            vs[i, 1] = vs[i, 1] + dq * ny
            r = abs(dpn) * imn
            ix, iy = dpn * nx, dpn * ny
            if friction:
                dpt = pt_new - p_t
                r = max(r, abs(dpt) * w_inv_mt[j, i])
                ix, iy = ix + dpt * -ny, iy + dpt * nx
                omg[i] = omg[i] - radius[i] * dpt * inv_i[i]
                wpt[j, i] = pt_new
            vel[i, 0] = vel[i, 0] + inv_m[i] * ix
            vel[i, 1] = vel[i, 1] + inv_m[i] * iy
            if (ix != zero or iy != zero or dq != zero) and moved[i] == 0:
                wake(i, moved, live, order, n_live, n_end, slot_of)
            wpn[j, i] = pn_new
            res = max(res, r)
        for c in range(n_col):
            for s in range(v_end[c], v_end[c + 1]):
                i, p = iv[s, 0], iv[s, 1]
                r = fv[s]
                nx, ny, imn = r[_NX], r[_NY], r[_IMN]
                dvx, dvy = vel[i, 0] - vel[p, 0], vel[i, 1] - vel[p, 1]
                un = dvx * nx + dvy * ny
                p_n, p_t = r[_PN], r[_PT]
                pn_new = max(p_n + (r[_TN] - un) * r[_MN], zero)
                pt_new = p_t
                if friction:
                    ut = (dvx * -ny + dvy * nx) - (r[_RI] * omg[i] + r[_RP] * omg[p])
                    bound = mu * pn_new
                    pt_new = min(max(p_t + (r[_TT] - ut) * r[_MT], -bound), bound)
                dpn = pn_new - p_n
                gap_end = (r[_GAP] + half_dt * (r[_UN0] + un + imn * dpn)) + r[_TOI] * imn * pn_new
                split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
                q_old = r[_Q]
                q_new = max(q_old + (split - ((vs[i, 0] - vs[p, 0]) * nx + (vs[i, 1] - vs[p, 1]) * ny)) * r[_MN],
                            zero)
                r[_Q] = q_new
                dq = q_new - q_old
                dqi, dqp = dq * r[_MI], dq * r[_MP]
                vs[i, 0] = vs[i, 0] + dqi * nx
                vs[i, 1] = vs[i, 1] + dqi * ny
                vs[p, 0] = vs[p, 0] + dqp * -nx
                vs[p, 1] = vs[p, 1] + dqp * -ny
                rs = abs(dpn) * imn
                ix, iy = dpn * nx, dpn * ny
                if friction:
                    dpt = pt_new - p_t
                    rs = max(rs, abs(dpt) * r[_IMT])
                    ix, iy = ix + dpt * -ny, iy + dpt * nx
                    omg[i] = omg[i] - r[_RI] * dpt * r[_II]
                    omg[p] = omg[p] - r[_RP] * dpt * r[_IP]
                    r[_PT] = pt_new
                # the partner's slot has the opposite normal and tangent: the opposite impulse
                vel[i, 0] = vel[i, 0] + r[_MI] * ix
                vel[i, 1] = vel[i, 1] + r[_MI] * iy
                vel[p, 0] = vel[p, 0] + r[_MP] * -ix
                vel[p, 1] = vel[p, 1] + r[_MP] * -iy
                if ix != zero or iy != zero or dq != zero:
                    if moved[i] == 0:
                        wake(i, moved, live, order, n_live, n_end, slot_of)
                    if moved[p] == 0:
                        wake(p, moved, live, order, n_live, n_end, slot_of)
                r[_PN] = pn_new
                res = max(res, rs)
            # candidates of the overlap correction alone: no impulse of the velocity
            # solve (dpn = 0, no impact), so gap_end reduces to the start gap moved by
            # the mean normal velocity, exactly as in ``_solver._pass``
            for h in range(n_end[c], n_end[c] + n_live[c]):    # n_live[c] may grow meanwhile
                s = order[h]
                i, p = io[s, 0], io[s, 1]
                r = fo[s]
                nx, ny = r[0], r[1]
                un = (vel[i, 0] - vel[p, 0]) * nx + (vel[i, 1] - vel[p, 1]) * ny
                gap_end = r[2] + half_dt * (r[3] + un)
                split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
                q_old = r[5]
                q_new = max(q_old + (split - ((vs[i, 0] - vs[p, 0]) * nx + (vs[i, 1] - vs[p, 1]) * ny)) * r[4],
                            zero)
                if q_new != q_old:
                    if moved[i] == 0:
                        wake(i, moved, live, order, n_live, n_end, slot_of)
                    if moved[p] == 0:
                        wake(p, moved, live, order, n_live, n_end, slot_of)
                    r[5] = q_new
                    dq = q_new - q_old
                    dqi, dqp = dq * inv_m[i], dq * inv_m[p]
                    vs[i, 0] = vs[i, 0] + dqi * nx
                    vs[i, 1] = vs[i, 1] + dqi * ny
                    vs[p, 0] = vs[p, 0] + dqp * -nx
                    vs[p, 1] = vs[p, 1] + dqp * -ny
        k += 1
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            pn[c, i] = pn[c, p] = fv[s, _PN]
            if friction:
                pt[c, i] = pt[c, p] = fv[s, _PT]
    out_res[0] = res
    out_k[0] = k
    out_swept[0] = swept



@njit(cache=True)
def _run(args, rets, like):
    """Every member of the batch: the leading axes under ``vmap``'s ``broadcast_all`` (one
    per nested ``vmap``), ahead of the (N, 2) velocities."""
    d_vel = _buffer(args, 0)[1]
    nb = 1
    for a in range(d_vel.size - 2):
        nb *= d_vel[a]
    n_p = d_vel[d_vel.size - 2]
    d_pn, d_wpn = _buffer(args, 2)[1], _buffer(args, 4)[1]
    n_col = d_pn[d_pn.size - 2]
    n_wall = d_wpn[d_wpn.size - 2]
    cn, cw = n_col * n_p, n_wall * n_p
    pc, pw, pv, pw3, pc3 = (n_col, n_p), (n_wall, n_p), (n_p, 2), (n_wall, n_p, 2), (n_col, n_p, 2)
    for b in range(nb):
        vel = _member(rets, 0, b, 2 * n_p, like).reshape(pv)
        omg = _member(rets, 1, b, n_p, like)
        vs = _member(rets, 2, b, 2 * n_p, like).reshape(pv)
        pn = _member(rets, 3, b, cn, like).reshape(pc)
        pt = _member(rets, 4, b, cn, like).reshape(pc)
        wpn = _member(rets, 5, b, cw, like).reshape(pw)
        wpt = _member(rets, 6, b, cw, like).reshape(pw)
        vel[:] = _member(args, 0, b, 2 * n_p, like).reshape(pv)
        omg[:] = _member(args, 1, b, n_p, like)
        vs[:] = 0
        pn[:] = _member(args, 2, b, cn, like).reshape(pc)
        pt[:] = _member(args, 3, b, cn, like).reshape(pc)
        wpn[:] = _member(args, 4, b, cw, like).reshape(pw)
        wpt[:] = _member(args, 5, b, cw, like).reshape(pw)
        f = [_member(args, k, b, cn, like).reshape(pc) for k in (10, 12, 13, 14, 15, 17, 18)]
        fw = [_member(args, k, b, cw, like).reshape(pw) for k in (22, 23, 24, 25, 26, 28, 29)]
        u = [_member(args, k, b, cn, _U8).reshape(pc) for k in (7, 8, 16)]
        uw = [_member(args, k, b, cw, _U8).reshape(pw) for k in (19, 20, 27)]
        ints = _member(args, 35, b, 2, _I32)
        solve(vel, omg, vs, pn, pt, wpn, wpt, _member(args, 6, b, cn, _I32).reshape(pc),
              u[0], u[1], _member(args, 9, b, 2 * cn, like).reshape(pc3), f[0],
              _member(args, 11, b, n_p, like), f[1], f[2], f[3], f[4], u[2], f[5], f[6],
              uw[0], uw[1], _member(args, 21, b, 2 * cw, like).reshape(pw3), fw[0], fw[1], fw[2], fw[3], fw[4],
              uw[2], fw[5], fw[6],
              _member(args, 30, b, n_p, like), _member(args, 31, b, n_p, like), _member(args, 32, b, 1, like)[0],
              _member(args, 33, b, 1, like)[0], _member(args, 34, b, 7, like), ints[0], ints[1] != 0,
              _member(rets, 7, b, 1, like), _member(rets, 8, b, 1, _I32), _member(rets, 9, b, 1, _I32))


@njit(cache=True)
def _handle(frame, like):
    """The XLA_FFI_Handler's body, for arrays of ``like``'s dtype; 0 (NULL: no error).  The
    call frame in 64-bit words: extension_start at 1, stage (int32) at 4, args.args at 9,
    rets.rets at 14 (xla/ffi/api/c_api.h, API 0.3)."""
    ext = frame[1]
    if ext != 0 and carray(_pointer(ext, _I32), 4)[2] == 1:
        # XLA_FFI_Extension_Metadata: report the API version (0.3) and no traits
        addr = carray(_pointer(ext, _I64), 4)[3]
        md, md32 = carray(_pointer(addr, _I64), 6), carray(_pointer(addr, _I32), 12)
        md[1] = 24
        md[2] = 0
        md32[6] = 0
        md32[7] = 3
        md32[8] = 0
        md[5] = 0
        return 0
    if (frame[4] & 0xFFFFFFFF) != 3:
        return 0                      # only the execute stage does work
    _run(carray(_pointer(frame[9], _I64), N_ARGS), carray(_pointer(frame[14], _I64), N_RETS), like)
    return 0


_F32, _F64 = np.empty(0, np.float32), np.empty(0, np.float64)
_SIGNATURE = types.int64(types.CPointer(types.int64))   # XLA_FFI_Error* (XLA_FFI_CallFrame*)


def make_handler(dtype):
    """The XLA_FFI_Handler for arrays of ``dtype`` ("float32" or "float64"), compiled on
    first use of that precision (numba caches it)."""
    if dtype == "float32":
        @cfunc(_SIGNATURE, cache=True)
        def handler_float32(frame):
            return _handle(frame, _F32)
        return handler_float32

    @cfunc(_SIGNATURE, cache=True)
    def handler_float64(frame):
        return _handle(frame, _F64)
    return handler_float64

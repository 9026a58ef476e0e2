"""The Gauss-Seidel sweeps of one step as one compiled loop (numba), and the XLA FFI
handler that calls it (``_native`` binds it into JAX).

The loop (``solve_at``) computes each candidate pair's slot from the positions and
velocities, as ``_solver.pair_contacts`` does, and makes the updates of ``_solver._pass``
in the arrays' precision (to round-off), over the slots that can change anything; the
derivative loops (``_tangents``, ``_adjoint``) replay it with a log (``replay_at``).
``make_handler`` compiles the handler for one precision, or loads it from numba's cache
next to this file (cold: about 30 s on the 2-core development machine; cached: 0.6 s).
"""

import numpy as np
from numba import carray, cfunc, njit, prange, types
from numba.core.extending import intrinsic

__all__ = ["solve_at", "replay_at", "impulse", "max_slope", "at_operands", "at_floats", "results_at",
           "frame_buffers", "make_handler", "threads_safe", "start_threads", "N_ARGS_AT", "N_RETS_AT",
           "N_CONSTS"]

N_ARGS_AT, N_RETS_AT, N_CONSTS = 31, 13, 9
"""The step's call, from the pairs' positions (``solve_at``; ``_native._at_operands``): its
operands and results (the derivative loops' calls begin with its operands), and the
constants (0, dt/2, dt, relax, tol, inf, 1/dt, 1/2, 1), in the arrays' dtype."""


@intrinsic
def pointer(typingctx, addr, like):
    """The address ``addr`` (int64) as a pointer to elements of the array ``like``'s dtype."""
    sig = types.CPointer(like.dtype)(types.int64, like)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))
    return sig, codegen


I64, I32, U8 = np.empty(0, np.int64), np.empty(0, np.int32), np.empty(0, np.uint8)


@njit(cache=True)
def buffer(ptrs, k):
    """(data address, dims) of XLA_FFI_Buffer number k of ``ptrs`` (64-bit words: data
    at 3, rank at 4, dims at 5)."""
    b = carray(pointer(ptrs[k], I64), 6)
    return b[3], carray(pointer(b[5], I64), b[4])


@njit(cache=True)
def member(ptrs, k, b, size, like):
    """Member b of buffer k (``size`` elements per member) as a flat array of ``like``'s dtype."""
    return carray(pointer(buffer(ptrs, k)[0], like), (b + 1) * size)[b * size:(b + 1) * size]


# columns of a listed pair's row: normal, inverse masses W_n, W_t, targets, start gap and
# normal velocity, time-of-impact factor, radii, inverse masses and inertias of both ends,
# then the accumulated impulses and correction
NX, NY, IMN, IMT, TN, TT, GAP, UN0, TOI, RI, RP, MI, MP, II, IP, PN, PT, Q, MN, MT = range(20)
NV = 20


@njit(inline="always")
def impulse(p_n, p_t, nx, ny):
    """The impulse vector P_n n + P_t t of a contact (t = (-n_y, n_x))."""
    return p_n * nx - p_t * ny, p_n * ny + p_t * nx


@njit(inline="always")
def max_slope(a, b, zero, half, one):
    """d max(a, b) / da as JAX takes it: 1, 0, or half at a tie (the derivative loops')."""
    return one if a > b else (zero if a < b else half)


@njit(inline="always")
def _end_budget(share, vx, vy, sx, sy, rsv, w_v):
    """A sleeping slot's budget at one end (``_sweeps``): its ``share`` of the margins less
    the round-off the step's updates of that particle may add to its sum of changes (``rsv``
    of its velocity (vx, vy), weighted ``w_v``, and split velocity (sx, sy))."""
    return share - rsv * (w_v * (abs(vx) + abs(vy)) + abs(sx) + abs(sy))


@njit(inline="always")
def _push(a, i, p, mi, mp, ix, iy):
    """A pair's impulse (ix, iy) into rows i (times mi) and p (times -mp) of ``a``."""
    a[i, 0] = a[i, 0] + mi * ix
    a[i, 1] = a[i, 1] + mi * iy
    a[p, 0] = a[p, 0] - mp * ix
    a[p, 1] = a[p, 1] - mp * iy


@njit(cache=True)
def rouse(i, bound, k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv):
    """Particle i has changed, by ``bound`` in all, in sweep k (``_sweeps``): its sleeping
    slots whose limit at i that exceeds join their colours' live lists (ids below ``mv``:
    the velocity solve's, list 0; the others: the correction's alone, list 1), for good
    (``restless``) if they slept less than a sweep.  Returns the least limit at i of those
    that sleep on."""
    least = np.inf
    for c in range(slot_of.shape[0]):
        s = slot_of[c, i]
        if s >= 0 and asleep[s] != 0:
            at = limit[s, 0] if (iv[s, 0] if s < mv else io[s - mv, 0]) == i else limit[s, 1]
            if bound > at:
                asleep[s] = 0
                if k - slept_at[s] <= 1:
                    restless[s] = 1
                kind = 0 if s < mv else 1
                order[start[kind, c] + n_live[kind, c]] = s
                n_live[kind, c] += 1
            else:
                least = min(least, at)
    return least

@njit(cache=True, error_model="numpy")
def solve_at(vel, omg, vs, shift, pn, pt, wpn, wpt, pn0, pt0, partner, x, x_lo, v, radius, eps, beta0, w_valid,
             w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts,
             geo, sweeps, friction, out_res, out_k, out_swept, out_impact, out_overlap, record=False):
    """One member.  Each listed pair's slot is computed here, once, as
    ``_solver.pair_contacts`` computes it for its lower end (``_listing_at``).  ``vel``,
    ``omg`` hold the free velocities and spins (before the warm start), ``wpn``, ``wpt``
    the walls' warm start; all are updated in place: the warm start is applied to the
    velocities first (``_solver.apply_impulses``), then the sweeps run.  ``pn0``, ``pt0``:
    the cache's impulses (the warm start of the slots of the velocity solve); ``pn``,
    ``pt`` (zeros) receive the step's, ``vs`` (zeros) the split velocity, ``shift``
    (zeros) the impacts' position change at their time of impact
    (``_solver.impact_shift``); ``out_impact`` (C, N) whether a slot is an impact,
    ``out_overlap`` the largest overlap of a candidate (m, >= 0).  With ``record`` every
    contact update is logged for the derivative loops, which get the listing and the log
    returned.  ``consts`` (``N_CONSTS``) are in the arrays' dtype, so that every operation
    stays in that precision, in the order of ``_solver._pass``, except that the pairs' and
    the correction's divisions by W_n, W_t and dt are multiplications by reciprocals
    computed once per step (a division is the longest step of a contact update's
    dependency chain: 1.35 -> 1.08 ms for 20 sweeps in the arch phase; the results move by
    round-off, within the tests' 1e-5)."""
    fv, iv, fo, io, v_end, n_end, wj, wi, touched = _listing_at(partner, pn0, pt0, x, x_lo, v, omg, radius, inv_m,
                                                                inv_i, eps, beta0, w_near, consts, geo, friction,
                                                                out_impact, out_overlap)
    return _solve_listed(vel, omg, vs, shift, pn, pt, wpn, wpt, fv, iv, fo, io, v_end, n_end, wj, wi, touched,
                         w_valid, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, radius, inv_m,
                         inv_i, mu, mu_w, consts, sweeps, friction, out_res, out_k, out_swept, record)


@njit(cache=True, error_model="numpy")
def _listing_at(partner, pn0, pt0, x, x_lo, v, omg, radius, inv_m, inv_i, eps, beta0, w_near, consts, geo, friction,
                out_impact, out_overlap):
    """The listing: the rows of the pairs that can take an impulse (those of the velocity
    solve, list 0, with their warm start; the others: the correction's alone, list 1), by
    colour, and the listed walls, from the positions ``x`` (+ ``x_lo``), start velocities
    ``v`` and spins ``omg``: each candidate pair's slot as ``_solver._pair_geometry`` makes
    it at the pair's lower end (time of impact, normal at impact, targets; ``geo``: v_rest
    and 1 + 1/q, in the arrays' dtype), in the same operations and precision (the results
    agree with XLA's to an ulp or two)."""
    zero, half_dt, dt, half, one = consts[0], consts[1], consts[2], consts[7], consts[8]
    two = one + one
    four = two + two
    v_rest, w_t = geo[0], geo[1]
    n_col, n_p = partner.shape
    out_impact[:, :] = 0
    worst = zero
    fv = np.empty((n_col * n_p, NV), x.dtype)
    iv = np.empty((n_col * n_p, 2), np.int32)
    fo = np.empty((n_col * n_p, 6), x.dtype)
    io = np.empty((n_col * n_p, 2), np.int32)
    v_end = np.zeros(n_col + 1, np.int32)
    n_end = np.zeros(n_col + 1, np.int32)
    touched = np.zeros(n_p, np.uint8)
    mv = mn = 0
    for c in range(n_col):
        for i in range(n_p):
            p = partner[c, i]
            if p >= n_p or p <= i:
                continue
            ra, rb = radius[i], radius[p]
            dx = (x[i, 0] - x[p, 0]) + (x_lo[i, 0] - x_lo[p, 0])
            dy = (x[i, 1] - x[p, 1]) + (x_lo[i, 1] - x_lo[p, 1])
            vx, vy = v[i, 0] - v[p, 0], v[i, 1] - v[p, 1]
            d2 = dx * dx + dy * dy
            if d2 > zero:
                norm = np.sqrt(d2)
                inv = one / norm
                ux, uy = dx * inv, dy * inv
            else:
                norm, ux, uy = zero, zero, one
            gap = (norm - ra) - rb
            un_lin = vx * ux + vy * uy
            # an approach faster than v_rest is an impact if it closes the gap within the
            # step: at once if it is closed, else at the time of impact tau, the root of
            # (c, b, a) as ``_solver._root`` takes it; the normal is then the one at tau
            # branch-free: whether a pair approaches is data the predictor cannot learn
            # (a mispredicted branch cost a third of the listing in a run)
            approach = un_lin < -v_rest
            closed = gap <= zero
            reach = ra + rb
            cq, bq, aq = d2 - reach * reach, two * (dx * vx + dy * vy), vx * vx + vy * vy
            disc = bq * bq - four * aq * cq
            qr = half * (np.sqrt(max(disc, zero)) - bq)
            tq = cq / qr
            hit = approach & (not closed) & (disc >= zero) & (bq < zero) & (cq < qr) & (qr * qr > zero) & (tq <= dt)
            impact = hit | (approach & closed)
            tau = tq if hit else zero
            cx, cy = dx + vx * tau, dy + vy * tau
            dc2 = cx * cx + cy * cy
            inv_c = one / np.sqrt(dc2)
            nx = (cx * inv_c if dc2 > zero else zero) if hit else ux
            ny = (cy * inv_c if dc2 > zero else one) if hit else uy
            valid = impact or abs(un_lin) <= v_rest
            imn = inv_m[i] + inv_m[p]
            imt = w_t * imn
            un = vx * nx + vy * ny
            ut = (vx * -ny + vy * nx) - (ra * omg[i] + rb * omg[p])
            tn = -eps * un if impact else -max(gap, zero) / dt
            tt = -beta0 * ut
            worst = max(worst, -gap)
            touched[i] = touched[p] = 1
            out_impact[c, i] = out_impact[c, p] = impact
            if valid:
                iv[mv, 0], iv[mv, 1] = i, p
                r = fv[mv]
                r[NX], r[NY], r[IMN], r[IMT], r[TN], r[TT], r[GAP], r[UN0] = nx, ny, imn, imt, tn, tt, gap, un
                r[TOI] = (half_dt - tau) if impact else zero
                r[RI], r[RP], r[MI], r[MP] = ra, rb, inv_m[i], inv_m[p]
                r[II], r[IP], r[PN], r[Q] = inv_i[i], inv_i[p], pn0[c, i], zero
                r[PT] = pt0[c, i] if friction else zero
                r[MN], r[MT] = 1 / imn, 1 / imt
                mv += 1
            else:
                io[mn, 0], io[mn, 1] = i, p
                r = fo[mn]
                r[0], r[1], r[2], r[3], r[4], r[5] = nx, ny, gap, un, 1 / imn, zero
                mn += 1
        v_end[c + 1] = mv
        n_end[c + 1] = mn
    out_overlap[0] = worst
    wj, wi = _list_walls(w_near, touched)
    return fv[:mv], iv[:mv], fo[:mn], io[:mn], v_end, n_end, wj, wi, touched


@njit(cache=True)
def _list_walls(w_near, touched):
    """The listed wall slots (wall, particle), particle by particle within a wall; their
    particles marked in ``touched``."""
    n_wall, n_p = w_near.shape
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
    return wj[:mw], wi[:mw]


@njit(cache=True, error_model="numpy")
def _solve_listed(vel, omg, vs, shift, pn, pt, wpn, wpt, fv, iv, fo, io, v_end, n_end, wj, wi, touched, w_valid, w_n,
                  w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, radius, inv_m, inv_i, mu, mu_w,
                  consts, sweeps, friction, out_res, out_k, out_swept, record):
    """``solve_at`` from the listing on: the warm start, the sweeps, the end."""
    zero, half_dt = consts[0], consts[1]
    _warm_start(vel, omg, fv, iv, wj, wi, wpn, wpt, w_n, inv_m, inv_i, radius, friction, zero)
    asleep, n_live, start, order, slot_of, swept = _live(vel, omg, fv, iv, fo, io, v_end, n_end, touched, friction,
                                                         half_dt, zero)
    res, k, log, log_at = _sweeps(vel, omg, vs, wpn, wpt, fv, iv, fo, io, wj, wi, v_end, n_end, asleep, n_live,
                                  start, order, slot_of, w_valid, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt,
                                  w_impact, w_tau, w_un0, radius, inv_m, inv_i, mu, mu_w, consts, sweeps, friction,
                                  record)
    _finish(pn, pt, shift, fv, iv, v_end, wj, wi, wpn, wpt, w_n, w_impact, w_tau, inv_m, friction, half_dt, zero)
    out_res[0] = res
    out_k[0] = k
    out_swept[0] = swept
    return fv, iv, fo, io, wj, wi, v_end, n_end, log, log_at



@njit(cache=True, error_model="numpy")
def replay_at(vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap,
              w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps,
              friction):
    """``solve_at`` on copies of the start state, with its log: what the derivative loops
    (``_adjoint``, ``_tangents``) walk.  Returns the listing and the log, the walls'
    impulses the sweeps leave (a listed pair's are in its row) and the pairs' impact
    flags (C, N)."""
    pn, pt = np.zeros_like(pn0), np.zeros_like(pn0)
    wpn, wpt = wpn0.copy(), wpt0.copy()
    res, k, swept = np.empty(1, vel0.dtype), np.empty(1, np.int32), np.empty(1, np.int32)
    impact, overlap = np.empty(partner.shape, np.uint8), np.empty(1, vel0.dtype)
    out = solve_at(vel0.copy(), omg0.copy(), np.zeros_like(vel0), np.zeros_like(vel0), pn, pt, wpn, wpt, pn0, pt0,
                   partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn,
                   w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps, friction, res, k, swept,
                   impact, overlap, True)
    return out + (wpn, wpt, impact)


@njit(cache=True)
def at_operands(args, b, like, n_p, n_col, n_wall):
    """Member b of a derivative call's first ``N_ARGS_AT`` operands (those of the step's
    call), shaped as ``replay_at`` takes them."""
    cn, cw = n_col * n_p, n_wall * n_p
    pc, pw, pv = (n_col, n_p), (n_wall, n_p), (n_p, 2)
    f = lambda k, size: member(args, k, b, size, like)
    ints = member(args, 29, b, 2, I32)
    u = [member(args, k, b, cw, U8).reshape(pw) for k in (17, 18, 25)]
    w = [f(k, cw).reshape(pw) for k in (20, 21, 22, 23, 24, 26, 27)]
    return (f(0, 2 * n_p).reshape(pv), f(1, n_p), f(2, cn).reshape(pc), f(3, cn).reshape(pc), f(4, cw).reshape(pw),
            f(5, cw).reshape(pw), member(args, 6, b, cn, I32).reshape(pc), f(7, 2 * n_p).reshape(pv),
            f(8, 2 * n_p).reshape(pv), f(9, 2 * n_p).reshape(pv), f(10, n_p), f(13, 1)[0], f(14, 1)[0],
            u[0], u[1], f(19, 2 * cw).reshape((n_wall, n_p, 2)), w[0], w[1], w[2], w[3], w[4], u[2], w[5], w[6],
            f(11, n_p), f(12, n_p), f(15, 1)[0], f(16, 1)[0], f(28, N_CONSTS), f(30, 2), ints[0], ints[1] != 0)


@njit(cache=True)
def at_floats(ptrs, k0, b, like, n_p, n_col, n_wall):
    """Member b of buffers k0 .. k0 + 23, shaped as ``_native.AT_FLOATS`` (eps, beta0, mu and
    mu_wall as arrays of one): the derivative calls' tangents and cotangents."""
    cn, cw = n_col * n_p, n_wall * n_p
    pc, pw, pv = (n_col, n_p), (n_wall, n_p), (n_p, 2)
    f = lambda k, size: member(ptrs, k0 + k, b, size, like)
    return (f(0, 2 * n_p).reshape(pv), f(1, n_p), f(2, cn).reshape(pc), f(3, cn).reshape(pc), f(4, cw).reshape(pw),
            f(5, cw).reshape(pw), f(6, 2 * n_p).reshape(pv), f(7, 2 * n_p).reshape(pv), f(8, 2 * n_p).reshape(pv),
            f(9, n_p), f(10, n_p), f(11, n_p), f(12, 1), f(13, 1), f(14, 1), f(15, 1),
            f(16, 2 * cw).reshape((n_wall, n_p, 2)), f(17, cw).reshape(pw), f(18, cw).reshape(pw),
            f(19, cw).reshape(pw), f(20, cw).reshape(pw), f(21, cw).reshape(pw), f(22, cw).reshape(pw),
            f(23, cw).reshape(pw))


@njit(cache=True)
def results_at(ptrs, k0, b, like, n_p, n_col, n_wall):
    """Member b of buffers k0 .. k0 + 7, shaped as the sweeps' floating results (vel,
    omega, v_split, pn, pt, wall_pn, wall_pt, shift)."""
    cn, cw = n_col * n_p, n_wall * n_p
    f = lambda k, size: member(ptrs, k0 + k, b, size, like)
    return (f(0, 2 * n_p).reshape((n_p, 2)), f(1, n_p), f(2, 2 * n_p).reshape((n_p, 2)),
            f(3, cn).reshape((n_col, n_p)), f(4, cn).reshape((n_col, n_p)), f(5, cw).reshape((n_wall, n_p)),
            f(6, cw).reshape((n_wall, n_p)), f(7, 2 * n_p).reshape((n_p, 2)))


@njit(cache=True, error_model="numpy")
def _warm_start(vel, omg, fv, iv, wj, wi, wpn, wpt, w_n, inv_m, inv_i, radius, friction, zero):
    """``solve_at``'s warm start: the listed contacts' impulses of the last step, on the free velocities."""
    mv, mw = fv.shape[0], wj.shape[0]
    for s in range(mw):
        j, i = wj[s], wi[s]
        p_n, p_t = wpn[j, i], wpt[j, i]
        if p_n != zero or p_t != zero:
            ix, iy = impulse(p_n, p_t, w_n[j, i, 0], w_n[j, i, 1])
            vel[i, 0] = vel[i, 0] + inv_m[i] * ix
            vel[i, 1] = vel[i, 1] + inv_m[i] * iy
            if friction:
                omg[i] = omg[i] - radius[i] * p_t * inv_i[i]
    for s in range(mv):
        i, p = iv[s, 0], iv[s, 1]
        r = fv[s]
        p_n, p_t = r[PN], r[PT]
        if p_n != zero or p_t != zero:
            ix, iy = impulse(p_n, p_t, r[NX], r[NY])
            _push(vel, i, p, r[MI], r[MP], ix, iy)
            if friction:
                omg[i] = omg[i] - r[RI] * p_t * r[II]
                omg[p] = omg[p] - r[RP] * p_t * r[IP]


@njit(cache=True, error_model="numpy")
def _live(vel, omg, fv, iv, fo, io, v_end, n_end, touched, friction, half_dt, zero):
    """``solve_at``'s live lists: the slots whose update can change something, at the start velocities."""
    n_col, n_p = v_end.shape[0] - 1, vel.shape[0]
    mv, mn = fv.shape[0], fo.shape[0]
    # A slot whose two particles still have their start velocities and no split velocity
    # waits, off its colour's list of live slots, while its update would change nothing
    # with a zero derivative: a pair of the velocity solve without a warm start whose
    # Signorini update is strictly negative (P_n stays 0, so P_t is clipped to 0) and
    # whose predicted end gap is strictly open; a candidate of the overlap correction
    # alone whose predicted gap is open.  Most listed pairs of a falling pile are such
    # neighbours within the skin.  An impulse that reaches one of its particles
    # makes it live (``_sweeps``) -- exactly what the full pass would compute.
    # ``slot_of[c, i]``: particle i's slot in colour c (-1: none; ids from ``mv`` on:
    # the correction's alone), ``order``: the live lists (``start``), ``n_live``: their lengths,
    # ``asleep``: 1 for a waiting slot (``_sweeps`` wakes it).
    asleep = np.ones(mv + mn, np.uint8)
    n_live = np.zeros((2, n_col), np.int32)
    start = np.empty((2, n_col), np.int32)
    start[0, :] = v_end[:n_col]
    start[1, :] = mv + n_end[:n_col]
    order = np.empty(mv + mn, np.int32)
    slot_of = np.full((n_col, n_p), -1, np.int32)
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            slot_of[c, i] = slot_of[c, p] = s
            r = fv[s]
            nx, ny = r[NX], r[NY]
            dvx, dvy = vel[i, 0] - vel[p, 0], vel[i, 1] - vel[p, 1]
            un = dvx * nx + dvy * ny
            idle = r[PN] == zero and r[PT] == zero and r[PN] + (r[TN] - un) * r[MN] < zero
            if idle and friction:
                ut = (dvx * -ny + dvy * nx) - (r[RI] * omg[i] + r[RP] * omg[p])
                idle = r[PT] + (r[TT] - ut) * r[MT] != zero    # at B = 0 JAX's clip has a slope
            if idle:            # the update's end gap, its impulse terms zero
                idle = r[GAP] + half_dt * (r[UN0] + un) > zero
            if not idle:
                asleep[s] = 0
                order[start[0, c] + n_live[0, c]] = s
                n_live[0, c] += 1
    for c in range(n_col):
        for s in range(n_end[c], n_end[c + 1]):
            i, p = io[s, 0], io[s, 1]
            slot_of[c, i] = slot_of[c, p] = mv + s
            r = fo[s]
            un = (vel[i, 0] - vel[p, 0]) * r[0] + (vel[i, 1] - vel[p, 1]) * r[1]
            if r[2] + half_dt * (r[3] + un) < zero:
                asleep[mv + s] = 0
                order[start[1, c] + n_live[1, c]] = mv + s
                n_live[1, c] += 1
    swept = 0
    for i in range(n_p):
        swept += touched[i]
    return asleep, n_live, start, order, slot_of, swept


@njit(cache=True, error_model="numpy")
def _sweeps(vel, omg, vs, wpn, wpt, fv, iv, fo, io, wj, wi, v_end, n_end, asleep, n_live, start, order,
            slot_of, w_valid, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, radius, inv_m, inv_i,
            mu, mu_w, consts, sweeps, friction, record):
    """``solve_at``'s sweeps (and with ``record`` their log): (residual, sweeps done, log, log_at)."""
    zero, half_dt, relax, tol, inf, inv_dt = consts[0], consts[1], consts[3], consts[4], consts[5], consts[6]
    n_col = v_end.shape[0] - 1
    n_p = vel.shape[0]
    mv, mn, mw = fv.shape[0], fo.shape[0], wj.shape[0]
    qw = np.zeros(mw, vel.dtype)
    # the log: per update, what it started from (kind 0 wall, 1 pair, 2 correction
    # alone; its listed index), so that the reverse sweeps replay the updates backwards;
    # and kind 3, a pair waiting at its first visit: its derivative is that of its warm
    # start's impulse, which the update would have taken back (P_n, P_t = 0 -> 0)
    n_log = sweeps * (mw + mv + mn) if record else 0
    log = np.empty((n_log, 9), vel.dtype)
    log_at = np.empty((n_log, 2), np.int32)
    e = 0

    # Sleeping slots.  A visit of a wall or of a candidate of the overlap correction alone
    # that leaves its impulses and correction at zero through strict clips (P_n, P_t, q = 0
    # before and after, each clip's argument nonzero) changes nothing, and its derivative is
    # the identity.  The slot then sleeps, unvisited and unlogged, while its next visits
    # would do the same: while its particles' motion since cannot close half of the margins
    # its clips had, s_n = u_n - target_n and s_q = v_split,n - split (m/s; the split moves
    # by at most ``c_split`` |du_n|); a margin not resolved above the round-off of its
    # terms (``fine``) keeps the slot awake.  A correction candidate leaves its colour's
    # live list: ``moved[i]`` bounds particle i's motion from above (its changes' |dv|_1,
    # weighted ``w_v``, plus |dv_split|_1, summed while i has sleeping slots, or for every
    # particle in a ``flow``), each sleeping slot has a ``limit`` on it at each
    # end (its share of the budget, less the round-off the updates a particle can take in a
    # step may add to the sum: ``rsv``), and a change of i past ``next_at[i]``, the
    # least of those at i, wakes the slots past theirs (``rouse``), for good if they slept
    # less than a sweep (``restless``: no slot churns).  A pair of the velocity solve that
    # waits (``_live``) is asleep from the start, with a budget from its margins where most
    # pairs wait (below), else none: any change of its particles wakes it.  A wall slot
    # keeps its place in the listing (a particle's walls are visited in order) and is
    # skipped while its particle's velocities, against those it fell asleep at (``ref_w``),
    # stay within the budget.  Most of a falling pile's
    # correction candidates and walls sleep; the pairs of the velocity solve, once awake,
    # are mostly the contacts at work (docs/performance.md, session 20).
    ulp = np.finfo(vel.dtype).eps
    fine = 64 * ulp
    c_split = 0.5 * max(1.0, relax)
    w_v = 1.0 + c_split                 # the velocity's weight in ``moved``
    moved = np.zeros(n_p)
    rsv = sweeps * (n_col + w_n.shape[0]) * ulp     # the round-off of the updates a particle can take
    next_at = np.full(n_p, np.inf)
    slept_at = np.full(mv + mn, -2, np.int32)      # the sweep a slot fell asleep in
    restless = np.zeros(mv + mn, np.uint8)
    limit = np.empty((mv + mn, 2))
    # A flow: most of the velocity solve's pairs wait.  There a waiting pair sleeps on the
    # margins of its clips at the start velocities (the split velocity is zero):
    # s_n = u_n - target_n and s_q = -split, a quarter of the lesser at each end; in a dense
    # pile their neighbours' changes cross such margins within a sweep, and the budgets cost
    # more than they save (docs/performance.md, session 23), so any change wakes them there.
    # And in a flow every particle keeps its motion count: whether it has sleeping slots is
    # a branch the predictor cannot learn there (an update that changes nothing adds zero);
    # in a dense pile it learns it, and the test saves the sums (session 24)
    flow = 2 * (mv - np.sum(n_live[0])) >= mv
    for s in range(mv + mn):
        if asleep[s] == 0:
            continue
        if s >= mv or not flow:      # woken by any change of its particles
            i, p = (iv[s, 0], iv[s, 1]) if s < mv else (io[s - mv, 0], io[s - mv, 1])
            limit[s, 0] = limit[s, 1] = next_at[i] = next_at[p] = 0.0
            continue
        i, p = iv[s, 0], iv[s, 1]
        r = fv[s]
        limit[s, 0] = limit[s, 1] = 0.0
        dvx, dvy = vel[i, 0] - vel[p, 0], vel[i, 1] - vel[p, 1]
        un = dvx * r[NX] + dvy * r[NY]
        gap_end = r[GAP] + half_dt * (r[UN0] + un)          # > 0: it waits
        s_n, s_q = un - r[TN], gap_end * inv_dt
        if (s_n > fine * (abs(dvx) + abs(dvy) + abs(r[TN])) and
                s_q > fine * (s_q + abs(r[GAP]) * inv_dt + half_dt * inv_dt * (abs(r[UN0]) + abs(un)))):
            quarter = 0.25 * min(s_n, s_q)
            b_i = _end_budget(quarter, vel[i, 0], vel[i, 1], zero, zero, rsv, w_v)
            b_p = _end_budget(quarter, vel[p, 0], vel[p, 1], zero, zero, rsv, w_v)
            if b_i > 0 and b_p > 0:
                limit[s, 0] = b_i / (1 + rsv)
                limit[s, 1] = b_p / (1 + rsv)
        next_at[i] = min(next_at[i], limit[s, 0])
        next_at[p] = min(next_at[p], limit[s, 1])
    asleep_w = np.zeros(mw, np.uint8)
    limit_w = np.zeros(mw)
    ref_w = np.empty((mw, 4), vel.dtype)

    res = inf
    k = 0
    while k < sweeps and (tol <= zero or res >= tol):
        res = zero
        for s in range(mw):
            j, i = wj[s], wi[s]
            if asleep_w[s] != 0 and (w_v * (abs(vel[i, 0] - ref_w[s, 0]) + abs(vel[i, 1] - ref_w[s, 1]))
                                     + abs(vs[i, 0] - ref_w[s, 2]) + abs(vs[i, 1] - ref_w[s, 3])) <= limit_w[s]:
                continue
            nx, ny = w_n[j, i, 0], w_n[j, i, 1]
            un = vel[i, 0] * nx + vel[i, 1] * ny
            p_n, p_t = wpn[j, i], wpt[j, i]
            imn = w_inv_mn[j, i]
            if record:
                g = log[e]
                g[0], g[1], g[2], g[3], g[4] = vel[i, 0], vel[i, 1], omg[i], vs[i, 0], vs[i, 1]
                g[5], g[6], g[7] = p_n, p_t, qw[s]
                log_at[e, 0], log_at[e, 1] = 0, s
                e += 1
            trial_n = p_n + (w_tn[j, i] - un) / imn
            pn_new = max(trial_n, zero)
            pt_new = p_t
            strict = w_valid[j, i] == 0 or trial_n < zero
            if friction:
                ut = (vel[i, 0] * -ny + vel[i, 1] * nx) - radius[i] * omg[i]
                bound = mu_w * pn_new
                trial_t = p_t + (w_tt[j, i] - ut) / w_inv_mt[j, i]
                pt_new = min(max(trial_t, -bound), bound)
                strict = strict and (w_valid[j, i] == 0 or trial_t != zero)
                if w_valid[j, i] == 0:
                    pt_new = zero
            if w_valid[j, i] == 0:
                pn_new = zero
            dpn = pn_new - p_n
            toi = (half_dt - w_tau[j, i]) if w_impact[j, i] != 0 else zero
            gap_end = (w_gap[j, i] + half_dt * (w_un0[j, i] + un + imn * dpn)) + toi * imn * pn_new
            split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
            q_old = qw[s]
            vsn = vs[i, 0] * nx + vs[i, 1] * ny
            trial_q = q_old + (split - vsn) / imn
            q_new = max(trial_q, zero)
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
            asleep_w[s] = 0
            if ix != zero or iy != zero or dq != zero:
                if flow or next_at[i] < np.inf:
                    moved[i] += w_v * (abs(inv_m[i] * ix) + abs(inv_m[i] * iy)) + abs(dq * nx) + abs(dq * ny)
                    if moved[i] > next_at[i]:
                        next_at[i] = rouse(i, moved[i], k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv)
            elif strict and trial_q < zero and p_n == zero and p_t == zero and q_old == zero:
                s_n = inf if w_valid[j, i] == 0 else un - w_tn[j, i]      # an absent wall keeps P = 0
                s_q = vsn - split
                asleep_w[s] = 1
                ref_w[s, 0], ref_w[s, 1], ref_w[s, 2], ref_w[s, 3] = vel[i, 0], vel[i, 1], vs[i, 0], vs[i, 1]
                limit_w[s] = 0.0
                if (s_n > fine * (abs(vel[i, 0]) + abs(vel[i, 1]) + abs(w_tn[j, i])) and
                        s_q > fine * (abs(vs[i, 0]) + abs(vs[i, 1]) + abs(split) + abs(w_gap[j, i]) * inv_dt
                                      + half_dt * inv_dt * (abs(w_un0[j, i]) + abs(un)))):
                    limit_w[s] = 0.5 * min(s_n, s_q)
            wpn[j, i] = pn_new
            res = max(res, r)
        for c in range(n_col):
            if record and k == 0:
                for s in range(v_end[c], v_end[c + 1]):
                    if asleep[s] != 0:          # none of this colour has been visited yet: waiting
                        log_at[e, 0], log_at[e, 1] = 3, s
                        e += 1
            # a colour is a matching: its updates rouse no slot of its own; with all its
            # pairs live (a dense pile) the live list is the listing itself, read in order
            every = n_live[0, c] == v_end[c + 1] - v_end[c]
            for h in range(start[0, c], start[0, c] + n_live[0, c]):
                s = h if every else order[h]
                i, p = iv[s, 0], iv[s, 1]
                r = fv[s]
                nx, ny, imn = r[NX], r[NY], r[IMN]
                dvx, dvy = vel[i, 0] - vel[p, 0], vel[i, 1] - vel[p, 1]
                un = dvx * nx + dvy * ny
                p_n, p_t = r[PN], r[PT]
                if record:
                    g = log[e]
                    g[0], g[1], g[2], g[3] = dvx, dvy, omg[i], omg[p]
                    g[4], g[5] = vs[i, 0] - vs[p, 0], vs[i, 1] - vs[p, 1]
                    g[6], g[7], g[8] = p_n, p_t, r[Q]
                    log_at[e, 0], log_at[e, 1] = 1, s
                    e += 1
                pn_new = max(p_n + (r[TN] - un) * r[MN], zero)
                pt_new = p_t
                if friction:
                    ut = (dvx * -ny + dvy * nx) - (r[RI] * omg[i] + r[RP] * omg[p])
                    bound = mu * pn_new
                    pt_new = min(max(p_t + (r[TT] - ut) * r[MT], -bound), bound)
                dpn = pn_new - p_n
                gap_end = (r[GAP] + half_dt * (r[UN0] + un + imn * dpn)) + r[TOI] * imn * pn_new
                split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
                q_old = r[Q]
                q_new = max(q_old + (split - ((vs[i, 0] - vs[p, 0]) * nx + (vs[i, 1] - vs[p, 1]) * ny)) * r[MN],
                            zero)
                r[Q] = q_new
                dq = q_new - q_old
                dqi, dqp = dq * r[MI], dq * r[MP]
                vs[i, 0] = vs[i, 0] + dqi * nx
                vs[i, 1] = vs[i, 1] + dqi * ny
                vs[p, 0] = vs[p, 0] + dqp * -nx
                vs[p, 1] = vs[p, 1] + dqp * -ny
                rs = abs(dpn) * imn
                ix, iy = dpn * nx, dpn * ny
                if friction:
                    dpt = pt_new - p_t
                    rs = max(rs, abs(dpt) * r[IMT])
                    ix, iy = ix + dpt * -ny, iy + dpt * nx
                    omg[i] = omg[i] - r[RI] * dpt * r[II]
                    omg[p] = omg[p] - r[RP] * dpt * r[IP]
                    r[PT] = pt_new
                # the partner's slot has the opposite normal and tangent: the opposite impulse
                vel[i, 0] = vel[i, 0] + r[MI] * ix
                vel[i, 1] = vel[i, 1] + r[MI] * iy
                vel[p, 0] = vel[p, 0] + r[MP] * -ix
                vel[p, 1] = vel[p, 1] + r[MP] * -iy
                if flow or next_at[i] < np.inf:
                    moved[i] += w_v * (abs(r[MI] * ix) + abs(r[MI] * iy)) + abs(dqi * nx) + abs(dqi * ny)
                    if moved[i] > next_at[i]:
                        next_at[i] = rouse(i, moved[i], k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv)
                if flow or next_at[p] < np.inf:
                    moved[p] += w_v * (abs(r[MP] * ix) + abs(r[MP] * iy)) + abs(dqp * nx) + abs(dqp * ny)
                    if moved[p] > next_at[p]:
                        next_at[p] = rouse(p, moved[p], k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv)
                r[PN] = pn_new
                res = max(res, rs)
            # candidates of the overlap correction alone: no impulse of the velocity
            # solve (dpn = 0, no impact), so gap_end reduces to the start gap moved by
            # the mean normal velocity, exactly as in ``_solver._pass``
            kept = start[1, c]
            for h in range(start[1, c], start[1, c] + n_live[1, c]):
                z = order[h]
                s = z - mv
                i, p = io[s, 0], io[s, 1]
                r = fo[s]
                nx, ny = r[0], r[1]
                if record:
                    g = log[e]
                    g[0], g[1] = vel[i, 0] - vel[p, 0], vel[i, 1] - vel[p, 1]
                    g[2], g[3], g[4] = vs[i, 0] - vs[p, 0], vs[i, 1] - vs[p, 1], r[5]
                    log_at[e, 0], log_at[e, 1] = 2, s
                    e += 1
                un = (vel[i, 0] - vel[p, 0]) * nx + (vel[i, 1] - vel[p, 1]) * ny
                gap_end = r[2] + half_dt * (r[3] + un)
                split = -(max(gap_end, zero) + relax * min(gap_end, zero)) * inv_dt
                q_old = r[5]
                dsx, dsy = vs[i, 0] - vs[p, 0], vs[i, 1] - vs[p, 1]
                vsn = dsx * nx + dsy * ny
                trial_q = q_old + (split - vsn) * r[4]
                q_new = max(trial_q, zero)
                if q_new != q_old:
                    r[5] = q_new
                    dq = q_new - q_old
                    dqi, dqp = dq * inv_m[i], dq * inv_m[p]
                    vs[i, 0] = vs[i, 0] + dqi * nx
                    vs[i, 1] = vs[i, 1] + dqi * ny
                    vs[p, 0] = vs[p, 0] + dqp * -nx
                    vs[p, 1] = vs[p, 1] + dqp * -ny
                    if flow or next_at[i] < np.inf:
                        moved[i] += abs(dqi * nx) + abs(dqi * ny)
                        if moved[i] > next_at[i]:
                            next_at[i] = rouse(i, moved[i], k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv)
                    if flow or next_at[p] < np.inf:
                        moved[p] += abs(dqp * nx) + abs(dqp * ny)
                        if moved[p] > next_at[p]:
                            next_at[p] = rouse(p, moved[p], k, asleep, slept_at, restless, order, n_live, start, slot_of, iv, io, limit, mv)
                elif q_old == zero and trial_q < zero and restless[z] == 0:     # no velocity impulse: no margin on u_n
                    s_q = vsn - split
                    if s_q > fine * (abs(dsx) + abs(dsy) + abs(split) + abs(r[2]) * inv_dt
                                     + half_dt * inv_dt * (abs(r[3]) + abs(un))):
                        half = 0.25 * s_q
                        b_i = _end_budget(half, vel[i, 0], vel[i, 1], vs[i, 0], vs[i, 1], rsv, w_v)
                        b_p = _end_budget(half, vel[p, 0], vel[p, 1], vs[p, 0], vs[p, 1], rsv, w_v)
                        if b_i > 0 and b_p > 0:
                            asleep[z] = 1
                            slept_at[z] = k
                            limit[z, 0] = moved[i] + b_i / (1 + rsv)
                            limit[z, 1] = moved[p] + b_p / (1 + rsv)
                            next_at[i] = min(next_at[i], limit[z, 0])
                            next_at[p] = min(next_at[p], limit[z, 1])
                            continue
                order[kept] = z
                kept += 1
            n_live[1, c] = kept - start[1, c]
        k += 1
    return res, k, log[:e], log_at[:e]


@njit(cache=True, error_model="numpy")
def _finish(pn, pt, shift, fv, iv, v_end, wj, wi, wpn, wpt, w_n, w_impact, w_tau, inv_m, friction, half_dt, zero):
    """``solve_at``'s end: the pairs' impulses into both of their slots, and the impacts' shift."""
    n_col = v_end.shape[0] - 1
    mv, mw = fv.shape[0], wj.shape[0]
    for c in range(n_col):
        for s in range(v_end[c], v_end[c + 1]):
            i, p = iv[s, 0], iv[s, 1]
            pn[c, i] = pn[c, p] = fv[s, PN]
            if friction:
                pt[c, i] = pt[c, p] = fv[s, PT]
    # impacts happen at their time of impact inside the step: (dt/2 - tau) W P
    for s in range(mv):
        i, p = iv[s, 0], iv[s, 1]
        r = fv[s]
        if r[TOI] != zero:
            ix, iy = impulse(r[PN], r[PT], r[NX], r[NY])
            _push(shift, i, p, r[MI], r[MP], r[TOI] * ix, r[TOI] * iy)
    for s in range(mw):
        j, i = wj[s], wi[s]
        if w_impact[j, i] != 0:
            toi = half_dt - w_tau[j, i]
            ix, iy = impulse(wpn[j, i], wpt[j, i], w_n[j, i, 0], w_n[j, i, 1])
            shift[i, 0] = shift[i, 0] + inv_m[i] * (toi * ix)
            shift[i, 1] = shift[i, 1] + inv_m[i] * (toi * iy)




@njit(cache=True)
def sizes(args):
    """(members, N, colours, walls) of the call: the members are the leading axes of the
    velocities under ``vmap``'s ``broadcast_all`` (one per nested ``vmap``)."""
    d_vel = buffer(args, 0)[1]
    nb = 1
    for a in range(d_vel.size - 2):
        nb *= d_vel[a]
    d_pn, d_wpn = buffer(args, 2)[1], buffer(args, 4)[1]
    return nb, d_vel[d_vel.size - 2], d_pn[d_pn.size - 2], d_wpn[d_wpn.size - 2]


@njit(cache=True)
def _member(args, rets, like, b, n_p, n_col, n_wall):
    """Member b of the batch: its operands (``at_operands``) listed and swept as ``solve_at``
    does, into its results."""
    (vel0, omg0, pn0, pt0, wpn0, wpt0, partner, x, x_lo, v, radius, eps, beta0, w_valid, w_near, w_n, w_gap, w_inv_mn,
     w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, inv_m, inv_i, mu, mu_w, consts, geo, sweeps,
     friction) = at_operands(args, b, like, n_p, n_col, n_wall)
    cn, cw = n_col * n_p, n_wall * n_p
    pc, pw, pv = (n_col, n_p), (n_wall, n_p), (n_p, 2)
    r = lambda k, size: member(rets, k, b, size, like)
    vel, omg, vs, shift = r(0, 2 * n_p).reshape(pv), r(1, n_p), r(2, 2 * n_p).reshape(pv), r(10, 2 * n_p).reshape(pv)
    pn, pt, wpn, wpt = r(3, cn).reshape(pc), r(4, cn).reshape(pc), r(5, cw).reshape(pw), r(6, cw).reshape(pw)
    vel[:] = vel0
    omg[:] = omg0
    wpn[:] = wpn0
    wpt[:] = wpt0
    vs[:] = 0
    shift[:] = 0
    pn[:] = 0
    pt[:] = 0
    # the listing and the sweeps called here rather than through ``solve_at``: numba compiled
    # the handler 15-20 s slower that way
    fv, iv, fo, io, v_end, n_end, wj, wi, touched = _listing_at(
        partner, pn0, pt0, x, x_lo, v, omg, radius, inv_m, inv_i, eps, beta0, w_near, consts, geo, friction,
        member(rets, 11, b, cn, U8).reshape(pc), r(12, 1))
    _solve_listed(vel, omg, vs, shift, pn, pt, wpn, wpt, fv, iv, fo, io, v_end, n_end, wj, wi, touched, w_valid, w_n,
                  w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0, radius, inv_m, inv_i, mu, mu_w, consts,
                  sweeps, friction, r(7, 1), member(rets, 8, b, 1, I32), member(rets, 9, b, 1, I32), False)


@njit(cache=True)
def _run(args, rets, like):
    """Every member of the batch, one after another."""
    nb, n_p, n_col, n_wall = sizes(args)
    for b in range(nb):
        _member(args, rets, like, b, n_p, n_col, n_wall)


@njit(cache=True, parallel=True)
def _run_threads(args, rets, like):
    """Every member of the batch, the members shared out over numba's threads (one per
    core): they write disjoint results, so each equals its single run bit for bit."""
    nb, n_p, n_col, n_wall = sizes(args)
    for b in prange(nb):
        _member(args, rets, like, b, n_p, n_col, n_wall)


@njit(cache=True)
def frame_buffers(frame):
    """(execute, args, rets) of an XLA_FFI_CallFrame: whether the call does work (the
    execute stage), and the addresses of its operands' and results' buffer pointers.  The
    call frame in 64-bit words: extension_start at 1, stage (int32) at 4, args.args at 9,
    rets.rets at 14 (xla/ffi/api/c_api.h, API 0.3)."""
    ext = frame[1]
    if ext != 0 and carray(pointer(ext, I32), 4)[2] == 1:
        # XLA_FFI_Extension_Metadata: report the API version (0.3) and no traits
        addr = carray(pointer(ext, I64), 4)[3]
        md, md32 = carray(pointer(addr, I64), 6), carray(pointer(addr, I32), 12)
        md[1] = 24
        md[2] = 0
        md32[6] = 0
        md32[7] = 3
        md32[8] = 0
        md[5] = 0
        return False, 0, 0
    return (frame[4] & 0xFFFFFFFF) == 3, frame[9], frame[14]


@njit(cache=True)
def _handle(frame, like):
    """The XLA_FFI_Handler's body, for arrays of ``like``'s dtype; 0 (NULL: no error)."""
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run(carray(pointer(args, I64), N_ARGS_AT), carray(pointer(rets, I64), N_RETS_AT), like)
    return 0


@njit(cache=True)
def _handle_threads(frame, like):
    """``_handle`` with the batch's members on numba's threads (``_run_threads``)."""
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run_threads(carray(pointer(args, I64), N_ARGS_AT), carray(pointer(rets, I64), N_RETS_AT), like)
    return 0


F32, F64 = np.empty(0, np.float32), np.empty(0, np.float64)
SIGNATURE = types.int64(types.CPointer(types.int64))   # XLA_FFI_Error* (XLA_FFI_CallFrame*)


def threads_safe() -> bool:
    """Whether a batch's members may run on numba's threads: unless the environment says
    ``JAXGRAN_MEMBER_THREADS=0``, when numba's threading layer is one that several
    threads may call at once (TBB or OpenMP: XLA calls a kernel from one thread per
    device; numba's own "workqueue" layer would abort the process)."""
    import importlib
    import os

    import numba
    if os.environ.get("JAXGRAN_MEMBER_THREADS", "1") == "0":
        return False
    layer = str(numba.config.THREADING_LAYER)
    # "default" takes the first layer that loads, TBB then OpenMP before workqueue
    candidates = {"default": ("tbb", "omp"), "threadsafe": ("tbb", "omp"), "safe": ("tbb",), "tbb": ("tbb",),
                  "omp": ("omp",)}.get(layer, ())
    for name in candidates:
        try:
            importlib.import_module(f"numba.np.ufunc.{name}pool")
        except ImportError:
            continue
        return True
    return False


def start_threads():
    """Starts numba's thread pool here, with the GIL: a parallel loop first entered from
    compiled code on one of XLA's threads would start it without (a crash)."""
    import numba
    from numba.np.ufunc import parallel
    parallel._launch_threads()
    if numba.threading_layer() not in ("tbb", "omp"):
        raise RuntimeError(f"numba's threading layer is {numba.threading_layer()!r}, which XLA's threads may not "
                           "call at once: set JAXGRAN_MEMBER_THREADS=0")


def make_handler(dtype, threads=False):
    """The XLA_FFI_Handler for arrays of ``dtype`` ("float32" or "float64"), compiled on
    first use of that precision (numba caches it); with ``threads`` the one of batched
    calls, whose members share numba's threads.  One function per variant: numba caches
    no closure."""
    if threads:
        start_threads()
        if dtype == "float32":
            @cfunc(SIGNATURE, cache=True)
            def handler_float32_threads(frame):
                return _handle_threads(frame, F32)
            return handler_float32_threads

        @cfunc(SIGNATURE, cache=True)
        def handler_float64_threads(frame):
            return _handle_threads(frame, F64)
        return handler_float64_threads
    if dtype == "float32":
        @cfunc(SIGNATURE, cache=True)
        def handler_float32(frame):
            return _handle(frame, F32)
        return handler_float32

    @cfunc(SIGNATURE, cache=True)
    def handler_float64(frame):
        return _handle(frame, F64)
    return handler_float64

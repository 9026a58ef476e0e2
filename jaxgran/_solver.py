"""Contact geometry, targets and the colour-batched Gauss-Seidel sweeps of one step.

Time stepping (Moreau-Jean with theta = 1/2 for positions): over a step dt the
free velocity is v_f = v + g dt; the solver finds impulses P so that the end
velocity v+ = v_f + W P satisfies, at each contact,

  * impacts (approaching faster than ``v_rest`` and closing within the step):
    Newton restitution u_n+ >= -eps u_n(impact), complementary to P_n >= 0 (the
    RST_CLB law of LMGC90), the impact velocity taken at the time of impact tau
    inside the step; tangentially u_t+ = -beta0 u_t(impact) if |P_t| <= mu P_n,
    else sliding with |P_t| = mu P_n.  For one isolated collision this is the
    paper's eqs. (1)-(3) exactly;
  * lasting contacts (resting or pushed, approach slower than ``v_rest``): the
    gap may close but not reverse, u_n+ >= -max(gap, 0)/dt, with the same Coulomb
    tangential law.  No restitution here: restitution on resting contacts injects
    energy (resting spheres hop);
  * contacts faster than ``v_rest`` that free flight does not close within the
    step (fast approaches still open, fast separations) take no part: if another
    impulse closes them, they are impacts at the start of the next step, with the
    approach velocity they then really have.  A gap constraint here would couple
    a separating neighbour into a composite body, and Newton restitution across a
    composite that was not moving rigidly creates energy (an elastic gas heats).

Positions then move by x+ = x + dt (v + v+)/2 + (dt/2 - tau) dv_impact + dt v_split:
the middle term puts each impact at its time of impact (so gradients see the
impact time move with the initial conditions; a step-frozen impact gives the
wrong derivative), and ``v_split`` is a pseudo-velocity (split impulse) that removes
a fraction of any remaining overlap without touching the stored velocity, so
overlap correction injects no kinetic energy.  It acts on every candidate pair,
also those the velocity solve leaves out, and may close a predicted gap only up to
touching.

Contacts are slots: colour c, particle i, partner ``partner[c, i]`` (see
``_contacts``); walls are one slot per particle per present wall.  In its slot a
particle is "particle 1" of the law: the slot's normal points from the partner
into it, and the slot's impulse acts on it.  The two slots of a pair compute the
same scalars bit for bit (the geometry is computed in a fixed (min, max) order
and then only negated; IEEE negation, subtraction and sums are exactly
antisymmetric or commutative), so the impulses on the two particles are exactly
opposite.  A pass over one colour updates every particle at once, with no scatter.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ._law import contact_impulse, inv_mass, inv_masses, tangent as _tangent

__all__ = ["Contacts", "Solution", "pair_contacts", "pair_slots_jvp", "wall_contacts", "gauss_seidel", "passes",
           "inverse_masses", "apply_impulses", "warm_start", "impact_shift",
           "slot_impulse", "split_target", "WALL_NORMALS", "compensated", "two_sum"]

from ._walls import WALL_NORMALS  # noqa: E402 (inward unit normals, in the order of WALL_NAMES)


class Contacts(NamedTuple):
    """Per-slot data of one kind of contact (pairs: (C, N); walls: (W, N))."""

    partner: jax.Array   # index of the other particle (pairs), or the particle itself (walls)
    valid: jax.Array     # slot takes part in this step's solve: an impact or a lasting contact
    near: jax.Array      # slot takes part in the overlap correction: every candidate, whatever its velocity
    n: jax.Array         # (..., 2) unit normal from the partner (or wall) into this slot's particle
    gap: jax.Array       # surface separation at the start of the step, m (< 0: overlap)
    r: jax.Array         # radius of this slot's particle
    r_other: jax.Array   # radius of the partner (0 for walls)
    inv_mn: jax.Array    # normal inverse effective mass W_n, 1/kg
    inv_mt: jax.Array    # tangential inverse effective mass W_t, 1/kg
    target_n: jax.Array  # normal velocity target
    target_t: jax.Array  # tangential velocity target (sticking)
    impact: jax.Array    # slot is an impact this step
    tau: jax.Array       # time of impact inside the step, s (0 if none)
    un0: jax.Array       # normal velocity at the start of the step


def slot_impulse(c, pn, pt):
    """The impulse vector (..., 2) each slot's particle receives: P_n n + P_t t."""
    return pn[..., None] * c.n + pt[..., None] * _tangent(c.n)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


ROOT_T_MAX = 1.0
"""s: a time of impact later than this counts as none (no step is that long)."""


def _root(c, b, a):
    """Smallest positive root of a t^2 + b t + c = 0 for c > 0, b < 0 (approach), in
    the cancellation-free form t = c / q; inf when there is none (or it is later than
    ``ROOT_T_MAX``).  The unused branches stay finite in value and derivative: a root
    not taken (t > ROOT_T_MAX: q < c / ROOT_T_MAX, e.g. an approach at 1e-20 m/s) would
    give -c / q^2, which in float32 underflows to a division by zero, and the reverse
    pass's 0 * inf is a NaN that spreads through every later gradient."""
    disc = b * b - 4 * a * c
    pos = disc > 0
    q = 0.5 * (jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1)), 0) - b)
    hit = (disc >= 0) & (b < 0) & (c < ROOT_T_MAX * q) & (q * q > 0)
    return jnp.where(hit, c / jnp.where(hit, q, 1), jnp.inf)


def _targets(un, ut, tau, impact, gap, a_n, a_t, eps, beta0, dt):
    """Velocity targets of a slot (see the module docstring)."""
    un_imp, ut_imp = un + a_n * tau, ut + a_t * tau
    rest = dt - tau
    target_n = jnp.where(impact, -eps * un_imp + a_n * rest, -jnp.maximum(gap, 0) / dt)
    target_t = jnp.where(impact, -beta0 * ut_imp + a_t * rest, -beta0 * ut)
    return target_n, target_t


def pair_ends(values, partner, is_a):
    """(values[a], values[b]) of each pair slot, a = min and b = max of the slot's
    particle and its partner (``partner``: (C, N), an empty slot's own index; ``is_a``:
    the particle is a), from one gather of the partners' values."""
    other = values[partner]
    own = jnp.broadcast_to(values, other.shape)
    flip = is_a.reshape(is_a.shape + (1,) * (values.ndim - 1))
    return jnp.where(flip, own, other), jnp.where(flip, other, own)


def pair_contacts(cache, x, v, omega, radius, mass, q, params, dt, v_rest):
    """Slots of the particle pairs of ``cache`` at the start of a step.

    An impact is taken at its exact time of impact tau (straight relative motion:
    both particles feel the same gravity) and with the normal at that instant,
    so that one isolated collision reproduces ``collision`` to round-off.
    Derivatives: the tangents are taken in closed form (``pair_slots_jvp``).
    """
    x_lo = cache.x_lo if compensated(x) else None
    return _pair_slots(cache.partner, x, x_lo, v, omega, radius, mass, q, params.eps, params.beta0, dt, v_rest)


def _pair_geometry(partner, x, x_lo, v, omega, radius, mass, q, eps, beta0, dt, v_rest):
    """(slots, parts): ``pair_contacts``' slots, and the intermediate values their tangents need."""
    n_p = x.shape[0]
    i = jnp.arange(n_p, dtype=jnp.int32)[None, :]
    valid = near = partner < n_p
    p = jnp.where(valid, partner, i)
    is_a = i < p
    a, b = jnp.where(is_a, i, p), jnp.where(is_a, p, i)
    ra, rb = radius[a], radius[b]
    ab = lambda values: jnp.subtract(*pair_ends(values, p, is_a))
    d = ab(x)
    if x_lo is not None:
        d = d + ab(x_lo)
    vab = ab(v)
    d2 = _dot(d, d)
    norm = _safe_norm(d, d2)
    gap = norm - ra - rb
    reach = ra + rb
    u_n_lin = _dot(vab, _unit(d, d2))
    quad = (d2 - reach * reach, 2 * _dot(d, vab), _dot(vab, vab))       # c, b, a of the time of impact
    tau = _root(*quad)
    tau = jnp.where(gap <= 0, 0, tau)
    impact = valid & (u_n_lin < -v_rest) & (tau <= dt)
    valid = valid & (impact | (jnp.abs(u_n_lin) <= v_rest))
    tau = jnp.where(impact, tau, 0)
    dc = d + vab * tau[..., None]
    dc2 = _dot(dc, dc)
    n = _unit(dc, dc2)
    inv_mn, inv_mt = inv_masses(mass[a], mass[b], q)
    t = _tangent(n)
    un = _dot(vab, n)
    wa, wb = pair_ends(omega, p, is_a)
    ut = _dot(vab, t) - (ra * wa + rb * wb)
    zero = jnp.zeros_like(gap)
    tn, tt = _targets(un, ut, tau, impact, gap, zero, zero, eps, beta0, dt)
    sgn = jnp.where(is_a, 1.0, -1.0).astype(n.dtype)
    slots = Contacts(p, valid, near, sgn[..., None] * n, gap, radius[i] + zero, radius[p], inv_mn, inv_mt,
                     tn, tt, impact, tau, un)
    parts = dict(a=a, b=b, d=d, vab=vab, d2=d2, norm=norm, quad=quad, dc2=dc2, n=n, t=t, ut=ut, ra=ra, rb=rb, sgn=sgn)
    return slots, parts


@functools.partial(jax.custom_jvp, nondiff_argnums=(10, 11))
def _pair_slots(partner, x, x_lo, v, omega, radius, mass, q, eps, beta0, dt, v_rest):
    return _pair_geometry(partner, x, x_lo, v, omega, radius, mass, q, eps, beta0, dt, v_rest)[0]


def pair_slots_jvp(dt, v_rest, primals, tangents):
    """The slots' tangents in closed form from those of x (and x_lo), v, omega, eps and
    beta0: the same derivative as JAX's of ``_pair_geometry`` (to round-off), from a
    few arrays per slot.  Reverse mode stores these per step and reads them back, and
    JAX's own linearisation stored nearly every intermediate (docs/performance.md,
    session 16).  A tangent of radius, mass or q takes JAX's own derivative."""
    partner, x, x_lo, v, omega, radius, mass, q, eps, beta0 = primals
    floats, dfloats = primals[1:], tangents[1:]
    if not all(isinstance(t, SymbolicZero) for t in dfloats[4:7]):
        full = tuple(None if f is None else (jnp.zeros_like(f) if isinstance(t, SymbolicZero) else t)
                     for f, t in zip(floats, dfloats))
        return jax.jvp(lambda *f: _pair_geometry(partner, *f, dt, v_rest)[0], floats, full)
    dense = lambda t, like: jnp.zeros_like(like) if isinstance(t, SymbolicZero) else t
    slots, g = _pair_geometry(partner, x, x_lo, v, omega, radius, mass, q, eps, beta0, dt, v_rest)
    ia, ib = g["a"][..., None], g["b"][..., None]
    ends = lambda t, like: (_rows(dense(t, like), ia), _rows(dense(t, like), ib))
    diff = lambda t, like: jnp.subtract(*ends(t, like))
    dx, dlo, dv, dw = tangents[1:5]
    dd = diff(dx, x) if x_lo is None else diff(dx, x) + diff(dlo, x_lo)
    dvab = diff(dv, v)
    dwa, dwb = ends(dw, omega)
    d, vab, n, t, tau, gap, impact = g["d"], g["vab"], g["n"], g["t"], slots.tau, slots.gap, slots.impact
    col = lambda a: a[..., None]
    ok = g["d2"] > 0
    dgap = _dot(jnp.where(col(ok), d / col(jnp.where(ok, g["norm"], 1)), 0), dd)
    # the time of impact tau = c / q, the root of a tau^2 + b tau + c = 0 (``_root``), with
    # dc = 2 d.dd, db = 2 (vab.dd + d.dvab), da = 2 vab.dvab: tau's tangent is G.dd + H.dvab
    c0, b0, a0 = g["quad"]
    disc = b0 * b0 - 4 * a0 * c0
    pos = disc > 0
    sq = jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1)), 0)
    q_root = 0.5 * (sq - b0)
    hit = impact & (gap > 0)
    w = jnp.where(hit, 1 / jnp.where(hit, q_root, 1), 0)
    s = jnp.where(pos, 0.5 / jnp.where(pos, sq, 1), 0)
    k_a, k_b, k_d = w * (2 + 4 * tau * s * a0), w * tau * (1 - 2 * s * b0), 4 * w * tau * s * c0
    dtau = _dot(col(k_a) * d + col(k_b) * vab, dd) + _dot(col(k_b) * d + col(k_d) * vab, dvab)
    # the unit normal at the time of impact, n = dc / |dc| with dc = d + vab tau
    ddc = dd + dvab * col(tau) + vab * col(dtau)
    ok2 = g["dc2"] > 0
    inv = jnp.where(ok2, 1 / jnp.sqrt(jnp.where(ok2, g["dc2"], 1)), 0)
    dn = col(inv) * (ddc - n * col(_dot(n, ddc)))
    dun = _dot(dvab, n) + _dot(vab, dn)
    dut = _dot(dvab, t) + _dot(vab, _tangent(dn)) - (g["ra"] * dwa + g["rb"] * dwb)
    deps, dbeta0 = dense(tangents[8], eps), dense(tangents[9], beta0)
    # d max(gap, 0) / d gap, with JAX's half at a tie
    ramp = jnp.where(gap > 0, 1.0, jnp.where(gap == 0, 0.5, 0.0)).astype(gap.dtype)
    dtn = jnp.where(impact, -(deps * slots.un0 + eps * dun), -ramp * dgap / dt)
    dtt = -(dbeta0 * g["ut"] + beta0 * dut)
    none = lambda a: np.zeros(np.shape(a), jax.dtypes.float0)
    zero = jnp.zeros_like(gap)
    return slots, Contacts(none(slots.partner), none(slots.valid), none(slots.near), col(g["sgn"]) * dn, dgap,
                           zero, zero, zero, zero, dtn, dtt, none(impact), dtau, dun)


_pair_slots.defjvp(pair_slots_jvp, symbolic_zeros=True)


def _rows(values, index):
    """values[index[..., 0]] as one ``lax.gather`` (index (C, N, 1)), so that the transposes
    of a slot's gathers all keep the same two index arrays."""
    dims = jax.lax.GatherDimensionNumbers(offset_dims=tuple(range(index.ndim - 1, index.ndim + values.ndim - 2)),
                                          collapsed_slice_dims=(0,), start_index_map=(0,))
    return jax.lax.gather(values, index, dims, (1,) + values.shape[1:],
                          mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def compensated(x) -> bool:
    """Whether positions carry a low-order part (``ContactCache.x_lo``): in single
    precision.  A float32 coordinate of 0.1 m resolves 7e-9 m, more than a resting
    sphere's g dt^2 = 1e-9 m per step at dt = 1e-5 s, so without it the small
    position corrections of a resting column round away while compressions do not,
    and a tall column ratchets into overlap.  Static (decided by the dtype)."""
    return jnp.dtype(x.dtype).itemsize < 8


def two_sum(a, b):
    """(s, e) with s = fl(a + b) and s + e = a + b exactly (Knuth's TwoSum)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _safe_norm(d, d2):
    ok = d2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, d2, 1)), 0)


def _unit(d, d2):
    """d / |d|; coincident centres get a defined normal (+y), never NaN."""
    ok = d2 > 0
    inv = 1 / jnp.sqrt(jnp.where(ok, d2, 1))
    return jnp.where(ok[..., None], d * inv[..., None], jnp.array([0.0, 1.0], d.dtype))


def wall_contacts(walls, skin, x, x_lo, v, omega, radius, mass, q, params, dt, v_rest, gravity):
    """Slots of the present walls, one per particle per wall, stacked (W, N).

    ``x_lo``: the low-order part of the positions (see ``compensated``)."""
    names = walls.present()
    n_p = x.shape[0]
    normals = jnp.array([WALL_NORMALS[name] for name in names], x.dtype)                # (W, 2)
    pos = jnp.array([getattr(walls, name) for name in names], x.dtype)                   # (W,)
    coord = jnp.array([0 if name in ("left", "right") else 1 for name in names])
    side = jnp.array([1.0 if name in ("left", "bottom") else -1.0 for name in names], x.dtype)
    rel = x[:, coord].T - pos[:, None]                                            # (W, N)
    if compensated(x):
        rel = rel + x_lo[:, coord].T
    gap = side[:, None] * rel - radius[None, :]
    n = jnp.broadcast_to(normals[:, None, :], (len(names), n_p, 2))
    t = _tangent(n)
    un = _dot(v[None], n)
    ut = _dot(v[None], t) - radius[None, :] * omega[None, :]
    g = jnp.array(gravity, x.dtype)
    a_n, a_t = _dot(g, n), _dot(g, t)
    inv_mn, inv_mt = inv_masses(mass, jnp.inf, q)
    inv_mn, inv_mt = jnp.broadcast_to(inv_mn, gap.shape), jnp.broadcast_to(inv_mt, gap.shape)
    valid = near = gap < skin
    # time of impact under gravity: gap + un tau + a_n tau^2 / 2 = 0
    tau = jnp.where(gap <= 0, 0, _root(gap, un, 0.5 * a_n))
    impact = valid & (un < -v_rest) & (tau <= dt)
    valid = valid & (impact | (jnp.abs(un) <= v_rest))
    tau = jnp.where(impact, tau, 0)
    tn, tt = _targets(un, ut, tau, impact, gap, a_n, a_t, params.eps_wall, params.beta0_wall, dt)
    i = jnp.broadcast_to(jnp.arange(n_p, dtype=jnp.int32), gap.shape)
    r = jnp.broadcast_to(radius, gap.shape)
    return Contacts(i, valid, near, n, gap, r, jnp.zeros_like(r), inv_mn, inv_mt, tn, tt, impact, tau, un)


class Solution(NamedTuple):
    """What ``gauss_seidel`` returns."""
    vel: jax.Array       # (N, 2) velocities at the end of the step, m/s
    omega: jax.Array     # (N,) spins at the end of the step, rad/s
    v_split: jax.Array   # (N, 2) pseudo-velocity of the overlap correction, m/s
    impulses: tuple      # (pn, pt, wall_pn, wall_pt): pair (C, N) and wall (W, N) slot impulses, N s
    residual: jax.Array  # largest velocity correction of the last sweep, m/s
    sweeps: jax.Array    # sweeps done (int32)
    swept: jax.Array     # particles the sweeps ran over (int32): N, or less in a small system (``_active``),
                         # or the particles with a listed contact (the "numba" kernel, ``_native``)
    shift: jax.Array | None = None   # (N, 2) the impacts' position change, m (``impact_shift``); None: not taken
    pair_impact: jax.Array | None = None   # (C, N) the pair slots that are impacts, where the kernel computed
                                           # the slots itself (``_native.gauss_seidel_at``); None: the slots' own
    pair_overlap: jax.Array | None = None  # the largest overlap of a candidate pair there, m (>= 0)


def apply_impulses(c: Contacts, pn, pt, inv_m, inv_i, radius):
    """(dv, dw): the particles' velocity and spin changes, m/s and rad/s, from slot
    impulses (pn, pt), N s, given their inverse masses and inertias (1/kg, 1/(kg m^2))."""
    dv = inv_m[:, None] * jnp.sum(slot_impulse(c, pn, pt), axis=0)
    dw = -radius * inv_i * jnp.sum(pt, axis=0)
    return dv, dw


def warm_start(pairs: Contacts, walls: Contacts | None, warm, inv_m, inv_i, radius):
    """(dv, dw): the velocity and spin changes of the warm-start impulses ``warm`` =
    (pn, pt, wall_pn, wall_pt) of the pair and wall slots (``apply_impulses``)."""
    pn, pt, wall_pn, wall_pt = warm
    dv, dw = apply_impulses(pairs, pn, pt, inv_m, inv_i, radius)
    if walls is not None:
        dv2, dw2 = apply_impulses(walls, wall_pn, wall_pt, inv_m, inv_i, radius)
        dv, dw = dv + dv2, dw + dw2
    return dv, dw


def impact_shift(pairs: Contacts, walls: Contacts | None, impulses, inv_m, dt):
    """(N, 2) m: the position change that puts each impact at its time of impact tau inside
    the step, (dt/2 - tau) W P, from the impulses the sweeps leave (``Solution.impulses``)."""
    def one(c, pn, pt):
        toi = jnp.where(c.impact, 0.5 * dt - c.tau, 0)
        return jnp.sum(slot_impulse(c, toi * pn, toi * pt), axis=0)
    pn, pt, wall_pn, wall_pt = impulses
    dx = one(pairs, pn, pt)
    if walls is not None:
        dx = dx + one(walls, wall_pn, wall_pt)
    return inv_m[:, None] * dx


def split_target(gap_end, relax, dt):
    """The overlap correction's normal velocity target for a predicted end gap (m): close
    a gap only up to touching, open ``relax`` of an overlap, per step (m/s)."""
    return -(jnp.maximum(gap_end, 0) + relax * jnp.minimum(gap_end, 0)) / dt


def _pass(vel, omg, v_split, pn, pt, qn, c: Contacts, mu, inv_m, inv_i, friction, relax, dt, pair):
    """One Gauss-Seidel pass over one colour (or one wall): every particle at once.

    ``vel`` (N, 2), ``omg`` (N,) and ``v_split`` (N, 2): velocities, spins and the
    pseudo-velocity of the overlap correction.  Returns them updated, the slot's
    new impulses and the largest velocity correction of the pass (m/s).
    """
    n = c.n
    dv = vel - vel[c.partner] if pair else vel
    un = _dot(dv, n)
    if friction:
        spin = c.r * omg + c.r_other * omg[c.partner] if pair else c.r * omg
        ut = _dot(dv, _tangent(n)) - spin
        pn_new, pt_new = contact_impulse(un, ut, pn, pt, c.target_n, c.target_t, c.inv_mn, c.inv_mt, mu)
        pt_new = jnp.where(c.valid, pt_new, 0)
    else:
        pn_new, pt_new = jnp.maximum(0, pn + (c.target_n - un) / c.inv_mn), pt
    pn_new = jnp.where(c.valid, pn_new, 0)
    dpn = pn_new - pn
    # split impulse: remove part of the overlap predicted at the end of the step, and
    # never close a candidate's predicted gap beyond touching -- for every candidate, also
    # those left out of the velocity solve (a fast-separating overlapped pair could
    # otherwise be pushed into deeper overlap by its neighbours' corrections)
    gap_end = (c.gap + 0.5 * dt * (c.un0 + un + c.inv_mn * dpn)
               + jnp.where(c.impact, 0.5 * dt - c.tau, 0) * c.inv_mn * pn_new)
    target_split = split_target(gap_end, relax, dt)
    dv_split = v_split - v_split[c.partner] if pair else v_split
    qn_new = jnp.maximum(0, qn + (target_split - _dot(dv_split, n)) / c.inv_mn)
    qn_new = jnp.where(c.near, qn_new, 0)
    v_split = v_split + ((qn_new - qn) * inv_m)[:, None] * n
    res = jnp.abs(dpn) * c.inv_mn
    imp = dpn[:, None] * n
    if friction:
        dpt = pt_new - pt
        res = jnp.maximum(res, jnp.abs(dpt) * c.inv_mt)
        imp = imp + dpt[:, None] * _tangent(n)
        omg = omg - c.r * dpt * inv_i
    vel = vel + inv_m[:, None] * imp
    return vel, omg, v_split, pn_new, pt_new, qn_new, jnp.max(res, initial=0.0)


def _extrapolate(vel, omg, cur, prev, beta, pairs, walls, mu, mu_wall, inv_m, inv_i, friction):
    """Nesterov's step: impulses cur + beta (cur - prev), projected back onto the
    Coulomb cone (P_n >= 0, |P_t| <= mu P_n), and the velocities moved with them.
    Both slots of a pair extrapolate the same numbers, so momentum stays exact."""
    def one(c, pn, pt, ppn, ppt, mu):
        ypn = jnp.where(c.valid, jnp.maximum(0, pn + beta * (pn - ppn)), 0)
        ypt = jnp.clip(pt + beta * (pt - ppt), -mu * ypn, mu * ypn) if friction else pt
        return ypn, ypt, jnp.sum(slot_impulse(c, ypn - pn, ypt - pt), axis=0), -jnp.sum(c.r * (ypt - pt), axis=0)

    (pn, pt, wall_pn, wall_pt), (ppn, ppt, prev_wall_pn, prev_wall_pt) = cur, prev
    pn, pt, dv, dom = one(pairs, pn, pt, ppn, ppt, mu)
    if walls is not None:
        wall_pn, wall_pt, dv2, dom2 = one(walls, wall_pn, wall_pt, prev_wall_pn, prev_wall_pt, mu_wall)
        dv, dom = dv + dv2, dom + dom2
    vel = vel + inv_m[:, None] * dv
    omg = omg + inv_i * dom if friction else omg
    return vel, omg, (pn, pt, wall_pn, wall_pt)


def gauss_seidel(vel, omg, pairs: Contacts, walls: Contacts | None, warm, params, mass, radius, q,
                 sweeps, tol, friction, relax, dt, accelerate=False):
    """Sweep the walls and then the colours ``sweeps`` times (or until ``tol``).

    With ``tol`` > 0 the sweeps are a ``while_loop`` that stops at the first sweep
    whose largest correction is below ``tol``: it costs only the sweeps done, and
    supports forward-mode derivatives but not reverse mode (``jax.grad``); with
    ``tol`` = 0 they are a fixed-length scan, differentiable both ways.

    ``warm`` = (pn, pt, wall_pn, wall_pt), the warm-start impulses, already applied to
    ``vel``/``omg`` by the caller.  ``accelerate``: after sweep k < ``sweeps``
    the impulses are extrapolated by k/(k+3) of their last change (Nesterov) and
    projected back onto the cone; the last sweep (the cap, or the first below
    ``tol``) is plain.  Returns a ``Solution``.
    """
    return passes(vel, omg, pairs, walls, warm, params.mu, params.mu_wall, *inverse_masses(mass, radius, q),
                  sweeps, tol, friction, relax, dt, accelerate)


def inverse_masses(mass, radius, q):
    """(1/m, 1/I) of the particles, 1/kg and 1/(kg m^2), I = q m r^2 (1/inf = 0 for walls)."""
    inv_m = inv_mass(mass)
    return inv_m, inv_m / (q * radius * radius)


def passes(vel, omg, pairs: Contacts, walls: Contacts | None, warm, mu, mu_wall, inv_m, inv_i, sweeps, tol, friction,
           relax, dt, accelerate=False):
    """``gauss_seidel`` from the friction coefficients and the particles' inverse masses
    and inertias (1/kg, 1/(kg m^2)): what ``_native``'s loop takes."""
    qp = jnp.zeros_like(pairs.gap)
    qw = None if walls is None else jnp.zeros_like(walls.gap)

    def sweep(carry):
        (vel, omg, v_split), (pn, pt, wall_pn, wall_pt), (qp, qw), _, k = carry
        res = jnp.zeros((), vel.dtype)
        if walls is not None:
            outs = []
            for j in range(walls.gap.shape[0]):
                cj = jax.tree_util.tree_map(lambda a: a[j], walls)
                vel, omg, v_split, a1, a2, a3, r = _pass(vel, omg, v_split, wall_pn[j], wall_pt[j], qw[j], cj, mu_wall,
                                                   inv_m, inv_i, friction, relax, dt, pair=False)
                outs.append((a1, a2, a3))
                res = jnp.maximum(res, r)
            wall_pn, wall_pt, qw = (jnp.stack(z) for z in zip(*outs))

        def colour(cc, xs):
            vel, omg, v_split, res = cc
            c, pn_c, pt_c, q_c = xs
            vel, omg, v_split, a1, a2, a3, r = _pass(vel, omg, v_split, pn_c, pt_c, q_c, c, mu,
                                               inv_m, inv_i, friction, relax, dt, pair=True)
            return (vel, omg, v_split, jnp.maximum(res, r)), (a1, a2, a3)

        (vel, omg, v_split, res), (pn, pt, qp) = jax.lax.scan(colour, (vel, omg, v_split, res), (pairs, pn, pt, qp))
        return (vel, omg, v_split), (pn, pt, wall_pn, wall_pt), (qp, qw), res, k + 1

    if accelerate:
        plain = sweep

        def sweep(carry):
            (vel, omg, v_split), cur, qs, res, k = plain(carry[:5])
            kf = k.astype(vel.dtype)
            last = (k >= sweeps) | (res < tol) if tol > 0 else k >= sweeps
            beta = jnp.where(last, 0, kf / (kf + 3))
            vel, omg, y = _extrapolate(vel, omg, cur, carry[5], beta, pairs, walls, mu, mu_wall, inv_m, inv_i,
                                       friction)
            return (vel, omg, v_split), y, qs, res, k, cur

    big = jnp.asarray(jnp.inf, vel.dtype)
    init = ((vel, omg, jnp.zeros_like(vel)), warm, (qp, qw), big, jnp.zeros((), jnp.int32))
    if accelerate:
        init = init + (warm,)       # the previous sweep's impulses
    if tol > 0:
        # a converged step stops sweeping (under vmap: when its last member has)
        out = jax.lax.while_loop(lambda c: (c[4] < sweeps) & (c[3] >= tol), sweep, init)
    else:
        out, _ = jax.lax.scan(lambda c, _: (sweep(c), None), init, None, length=sweeps)
    (vel, omg, v_split), imp, _, res, k = out[:5]
    return Solution(vel, omg, v_split, imp, res, k, jnp.asarray(vel.shape[0], jnp.int32))

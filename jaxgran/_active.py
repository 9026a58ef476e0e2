"""The Gauss-Seidel solve restricted to the particles that take part in the step (the
``"xla"`` kernel's; the ``"numba"`` kernel, ``_native``, lists the contacts itself).

A dense sweep visits every slot, colours x particles, although in a flowing pile only
some particles have a contact that can take an impulse in the step (on the paper's fall
a third of the 1562 on average, at most two thirds).  ``solve`` gathers those particles,
at most ``capacity`` of them, into a small system, runs the very same sweeps on it
(``_solver.gauss_seidel``: no scatter inside a pass) and scatters the result back: one
gather and one scatter per step instead of per pass.

A particle takes part when it has an impact, a warm-started impulse, or a candidate whose
gap could close within the step at its start velocity approaching ``margin`` faster
(``taking_part``).  A slot
between two particles that do not take part keeps no impulse in the dense solve either
(their velocities do not change, and its gap stays open by ``margin`` dt), so the small
system can miss only slots at its border, where a neighbour's impulse closed a gap
faster than the margin.  After the solve every slot left out is checked at the end
velocities (``_left_out``); if one would take an impulse, the step is solved again with
those slots' particles added (``RETRIES`` times), and then dense; a step with more
particles taking part than ``capacity`` is solved dense.  So nothing is ever dropped:
the capacity and the margin set the cost, not which contacts are solved.
``Solution.swept`` counts the particles the sweeps ran over, every attempt included.

The fall-backs are ``lax.cond``s: under ``jax.vmap`` a ``cond`` becomes a select that
runs both branches, and in reverse mode the conds cost more than the small system saves
(a gradient through 200 steps of the paper's pile took 4.11 s against 3.53 s dense, and
compiled in 36 s against 20 s), so vmapped and reverse-differentiated runs should set
``Solver(compact=1.0)`` (``jaxgran.sweep`` and ``jaxgran.sensitivity`` do).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ._solver import Solution, gauss_seidel, split_target

__all__ = ["solve", "capacity", "screen_margin", "dense_if_transformed", "taking_part", "COMPACT_MIN_N",
           "COMPACT_MIN_SWEEPS", "COMPACT_FRACTION", "SCREEN_MARGIN"]

COMPACT_MIN_N = 1000
"""Below this many particles ``Solver(compact=None)`` solves dense: a small scene's solve
costs little, and the small system's program compiles about as long again."""

COMPACT_MIN_SWEEPS = 10
"""With fewer sweeps per step ``Solver(compact=None)`` solves dense: the small system
compiles about 2 s longer per program (4.2 s against 6.2 s for a chunk of the paper's pile
at 5 sweeps), more than it saves in a typical run (at 5 sweeps 0.1 ms per step, 6 %; at 20,
0.9 ms, 27 %)."""

COMPACT_FRACTION = 0.4
"""The capacity of ``Solver(compact=None)`` as a fraction of the particles (at least
``COMPACT_MIN_N``)."""

SCREEN_MARGIN = 0.1
"""The approach speed a slot is screened with, in units of sqrt(|g| d_max) (0.0099 m/s on
the paper's pile): within a step, impacts change neighbours' velocities by about this."""


def screen_margin(gravity, radius):
    """``SCREEN_MARGIN`` sqrt(|g| d_max), m/s (``radius`` may be traced)."""
    return SCREEN_MARGIN * math.sqrt(math.hypot(*gravity)) * jnp.sqrt(2 * jnp.max(radius))


def dense_if_transformed(solver):
    """``solver`` with ``compact=1.0`` unless it was set: for runs that are vmapped (a
    ``cond`` then runs both branches) or reverse-differentiated (there the conds cost more
    than the small system saves: 200 steps of the paper's pile, gradient 4.11 s against
    3.53 s dense, compilation 36 s against 20 s)."""
    return solver.replace(compact=1.0) if solver.compact is None else solver


def capacity(compact: float | None, n: int, sweeps: int) -> int:
    """Particles the small system holds for ``Solver.compact``, N = ``n`` particles and
    ``sweeps`` per step (a multiple of 64); ``n`` means the solve is dense."""
    auto = n >= COMPACT_MIN_N and sweeps >= COMPACT_MIN_SWEEPS
    fraction = compact if compact is not None else (COMPACT_FRACTION if auto else 1.0)
    k = 64 * math.ceil(fraction * n / 64)
    return n if k >= n else k


def _normal_velocity(c, vel, pair):
    """(C, N) normal relative velocity of each slot (pairs) or its particle (walls), m/s."""
    return jnp.sum((vel - vel[c.partner] if pair else vel[None]) * c.n, axis=-1)


def taking_part(pairs, walls, vel, dt, margin, warm):
    """(N,) bool: the particles with an impact, with a warm-started impulse (already in
    ``vel``, the start velocities, so only a solve that holds both ends may change it), or
    with a candidate whose gap could close within the step approaching ``margin`` m/s
    faster than at the start."""
    pn, pt, wall_pn, wall_pt = warm
    def screened(c, pair, p_n, p_t):
        un = _normal_velocity(c, vel, pair)
        return (c.impact | (p_n != 0) | (p_t != 0)
                | (c.near & (c.gap + dt * (jnp.minimum(un, c.un0) - margin) < 0)))
    part = jnp.any(screened(pairs, True, pn, pt), axis=0)
    if walls is not None:
        part = part | jnp.any(screened(walls, False, wall_pn, wall_pt), axis=0)
    return part


def _left_out(c, part, vel_in, vel, v_split, relax, dt):
    """(N,) bool: the particles outside the small system that a pair slot at its border
    would have to pull in: at the end velocities (``vel`` and ``v_split`` of the small
    system's particles, the start velocities ``vel_in`` of the others, which no impulse
    reached) a lasting contact closing faster than its gap allows, or a candidate the
    overlap correction would push apart.  ``c``: the small system's columns of the pair
    slots, partners still global.  Slots with no end in the system cannot need one (the
    screen left their gaps open by the margin), nor can wall slots."""
    n = part.shape[0]
    border = c.near & ~part[jnp.minimum(c.partner, n - 1)]
    un = jnp.sum((vel[None] - vel_in[c.partner]) * c.n, axis=-1)
    gap_end = c.gap + 0.5 * dt * (c.un0 + un)
    pushed = split_target(gap_end, relax, dt) - jnp.sum(v_split[None] * c.n, axis=-1) > 0
    closing = c.valid & (c.target_n - un > 0)
    need = border & (pushed | closing)
    return jnp.zeros((n,), bool).at[jnp.where(need, c.partner, n)].set(True, mode="drop")


RETRIES = 1
"""Times a step whose small system left out a slot that would take an impulse is solved
again with those slots' particles added, before it is solved dense."""


def solve(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction, relax, dt,
          accelerate=False, capacity=None, margin=0.0):
    """``_solver.gauss_seidel`` (same arguments and ``Solution``), over the particles that
    take part only (``taking_part``, screened with ``margin`` m/s), when they are at most
    ``capacity``; dense otherwise, or when a slot left out would take an impulse after
    ``RETRIES`` more attempts.  ``capacity`` None or >= N: dense."""
    n = vel.shape[0]
    dense = lambda: gauss_seidel(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction,
                                 relax, dt, accelerate)
    if capacity is None or capacity >= n:
        return dense()
    part = taking_part(pairs, walls, vel, dt, margin, warm)

    def small(part, k):
        """The solution over the particles ``part`` (at most ``k``), and the particles it
        wrongly left out."""
        idx = jnp.nonzero(part, size=k, fill_value=n)[0].astype(jnp.int32)
        here = jnp.arange(k, dtype=jnp.int32)
        local = jnp.full((n,), k, jnp.int32).at[idx].set(here, mode="drop")
        # the padding repeats a real particle (finite masses and normals: no NaN in a
        # gradient), takes part in nothing and is dropped on the way back
        src, real = jnp.minimum(idx, n - 1), (idx < n)[None, :]
        columns = lambda a: jnp.take(a, src, axis=1)
        rows = lambda a: jnp.take(a, src, axis=0)
        mine = jax.tree_util.tree_map(columns, pairs)          # partners still global
        mine = mine._replace(valid=mine.valid & real, near=mine.near & real)
        other = local[jnp.minimum(mine.partner, n - 1)]
        inside = other < k
        cp = mine._replace(partner=jnp.where(inside, other, here[None, :]), valid=mine.valid & inside,
                           near=mine.near & inside)
        cw = None
        if walls is not None:
            cw = jax.tree_util.tree_map(columns, walls)
            cw = cw._replace(partner=jnp.broadcast_to(here, cw.partner.shape), valid=cw.valid & real,
                             near=cw.near & real)
        sol = gauss_seidel(rows(vel), rows(omg), cp, cw, tuple(columns(a) for a in warm), params, rows(mass),
                           rows(radius), q, sweeps, tol, friction, relax, dt, accelerate)
        back = lambda full, a: full.at[idx].set(a, mode="drop")
        out = Solution(back(vel, sol.vel), back(omg, sol.omega), back(jnp.zeros_like(vel), sol.v_split),
                       tuple(jnp.zeros_like(w).at[:, idx].set(a, mode="drop") for w, a in zip(warm, sol.impulses)),
                       sol.residual, sol.sweeps, sol.swept)
        return out, _left_out(mine, part, vel, sol.vel, sol.v_split, relax, dt)

    def fitted(part, retries):
        return jax.lax.cond(jnp.sum(part, dtype=jnp.int32) <= capacity, lambda: attempt(part, retries), dense)

    def attempt(part, retries):
        out, missed = small(part, capacity)
        again = dense if retries == 0 else (lambda: fitted(part | missed, retries - 1))
        spent = lambda: (lambda s: s._replace(swept=s.swept + out.swept))(again())   # the work of both counts
        return jax.lax.cond(jnp.any(missed), spent, lambda: out)

    return fitted(part, RETRIES)

"""One contact-dynamics step: ``step`` and the pure step every run is made of
(``advance``), the contact cache it needs (``init_contacts``) and whether friction is
compiled in (``friction_on``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import _contacts
from ._contacts import ContactCache, allocate, rebuild_if_needed, relative_spread
from ._record import step_observables
from ._solver import compensated, gauss_seidel, pair_contacts, slot_impulse, two_sum, wall_contacts
from ._types import Params, Scene, Solver, State
from ._validate import is_concrete, prepare

__all__ = ["step", "advance", "init_contacts", "ensure_cache", "friction_on"]


def friction_on(solver: Solver, params: Params) -> bool:
    """Whether tangential impulses and rotation are compiled in (see ``Solver.friction``)."""
    if solver.friction is not None:
        return solver.friction
    leaves = (params.mu, params.mu_wall, params.beta0, params.beta0_wall)
    if not is_concrete(leaves):
        return True
    mu = max(float(np.max(np.abs(np.asarray(params.mu)))), float(np.max(np.abs(np.asarray(params.mu_wall)))))
    smooth = (np.all(np.asarray(params.beta0) == -1) and np.all(np.asarray(params.beta0_wall) == -1))
    return not (mu == 0 or smooth)


def init_contacts(scene: Scene, state: State, solver: Solver) -> State:
    """Return ``state`` with a freshly sized contact cache (concrete values only).

    A batched state (``x`` of shape (B, N, 2), for ``jax.vmap``) gets one cache
    per member, all with the largest capacities over the batch, stacked.
    """
    scene, _, state = prepare(scene, None, state, solver, batched=True)
    n_walls = len(scene.walls.present())
    if np.ndim(state.x) == 2:
        return state.replace(contacts=allocate(state.x, scene.radius, n_walls, solver, v=state.v))
    xs, vs = np.asarray(state.x), np.asarray(state.v)
    trial = [allocate(x, scene.radius, n_walls, solver, v=v) for x, v in zip(xs, vs)]
    fixed = solver.replace(
        skin=max(c.skin for c in trial), max_neighbors=max(c.max_neighbors for c in trial),
        max_per_cell=max(c.max_per_cell for c in trial), max_colors=max(c.max_colors for c in trial))
    caches = [allocate(x, scene.radius, n_walls, fixed) for x in xs]
    return state.replace(contacts=jax.tree_util.tree_map(lambda *a: jnp.stack(a), *caches))


def ensure_cache(scene, state, solver):
    """``state`` with a contact cache: its own, or a freshly sized one (concrete values only)."""
    # another engine's state (the ED engine's EDState) carries no contact cache: build one
    if isinstance(state.contacts, ContactCache):
        return state
    if not is_concrete((state.x, scene.radius)):
        raise ValueError(
            "state.contacts is None inside a trace: call jaxgran.init_contacts(scene, state, solver) "
            "outside jit/vmap/grad first (it sizes the contact buffers from concrete positions)")
    return init_contacts(scene, state, solver)


def advance(scene: Scene, params: Params, state: State, solver: Solver, friction: bool, record: tuple):
    """One step; returns (state, info, per-step observables)."""
    x, v, omega = state.x, state.v, state.omega
    dt = solver.dt
    cache = state.contacts
    n_walls = len(scene.walls.present())
    radius, mass, q = scene.radius, scene.mass, scene.q

    cache, rebuild = rebuild_if_needed(cache, x, radius, n_walls)

    gravity = scene.gravity
    has_gravity = any(g != 0.0 for g in gravity)
    g_abs = math.hypot(*gravity)
    v_rest = 2.0 * g_abs * dt   # approach slower than two steps of free fall is resting, not an impact

    pairs = pair_contacts(cache, x, v, omega, radius, mass, q, params, dt, v_rest)
    walls = (wall_contacts(scene.walls, cache.skin, x, cache.x_lo, v, omega, radius, mass, q, params, dt, v_rest, gravity)
             if n_walls else None)

    # free flight, then the warm start: last step's impulses of contacts that persist
    vf = v + jnp.asarray(gravity, x.dtype) * dt if has_gravity else v
    pn = jnp.where(pairs.valid, cache.pn, 0)
    pt = jnp.where(pairs.valid, cache.pt, 0) if friction else jnp.zeros_like(cache.pn)
    wall_pn = jnp.where(walls.valid, cache.wall_pn, 0) if n_walls else cache.wall_pn
    wall_pt = (jnp.where(walls.valid, cache.wall_pt, 0) if friction else jnp.zeros_like(cache.wall_pt)) if n_walls else cache.wall_pt
    dv, dw = _apply(pairs, pn, pt, mass, radius, q)
    if n_walls:
        dv2, dw2 = _apply(walls, wall_pn, wall_pt, mass, radius, q)
        dv, dw = dv + dv2, dw + dw2
    v0 = vf + dv
    w0 = omega + dw if friction else omega

    vel, omg, v_split, (pn, pt, wall_pn, wall_pt), res, nsweeps = gauss_seidel(
        v0, w0, pairs, walls, (pn, pt, wall_pn, wall_pt), params, mass, radius, q,
        solver.sweeps, solver.tol, friction, solver.overlap_relax, dt, solver.accelerate)
    if not friction:
        omg = omega

    # impacts happen at their time of impact tau inside the step, not at its middle
    toi = jnp.where(pairs.impact, 0.5 * dt - pairs.tau, 0)
    dx, _ = _apply(pairs, toi * pn, toi * pt, mass, radius, q)
    if n_walls:
        toiw = jnp.where(walls.impact, 0.5 * dt - walls.tau, 0)
        dxw, _ = _apply(walls, toiw * wall_pn, toiw * wall_pt, mass, radius, q)
        dx = dx + dxw
    move = 0.5 * dt * (v + vel) + dx + dt * v_split
    if compensated(x):
        x_new, x_lo = two_sum(x, move + cache.x_lo)
    else:
        x_new, x_lo = x + move, cache.x_lo

    moved = relative_spread(x_new - x)                    # relative motion, as for the rebuild
    overflow = cache.overflow | jnp.where(moved > (0.5 * cache.skin) ** 2, _contacts.OVERFLOW_SKIN, 0)
    # warm start lasting contacts only: an impact does not repeat in the next step
    keep = lambda imp, c: jnp.where(imp.impact, 0, c)
    cache = ContactCache(partner=cache.partner, pn=keep(pairs, pn), pt=keep(pairs, pt),
                         wall_pn=keep(walls, wall_pn) if n_walls else wall_pn, wall_pt=keep(walls, wall_pt) if n_walls else wall_pt,
                         x_ref=cache.x_ref, x_lo=x_lo,
                         overflow=overflow.astype(jnp.int32), skin=cache.skin, max_neighbors=cache.max_neighbors,
                         max_per_cell=cache.max_per_cell, color_rounds=cache.color_rounds)
    new_state = State(x=x_new, v=vel, omega=omg, t=state.t + dt, contacts=cache)

    # every candidate counts, also those the velocity solve leaves out this step
    overlap = jnp.max(jnp.where(pairs.near, -pairs.gap, 0), initial=0.0)
    n_contacts = jnp.sum(pn > 0, dtype=jnp.int32) // 2
    if n_walls:
        overlap = jnp.maximum(overlap, jnp.max(jnp.where(walls.near, -walls.gap, 0), initial=0.0))
        n_contacts = n_contacts + jnp.sum(wall_pn > 0, dtype=jnp.int32)
    info = {
        "n_contacts": n_contacts,
        "max_overlap": jnp.maximum(overlap, 0),
        "residual": res,
        "sweeps": nsweeps,
        "overflow": overflow.astype(jnp.int32),
        "rebuilt": rebuild,
    }
    obs = step_observables(record, scene, pairs, walls, pn, pt, wall_pn, wall_pt)
    return new_state, info, obs


def _apply(c, pn, pt, mass, radius, q):
    """Velocity and spin changes of the particles from slot impulses (pn, pt)."""
    dv = jnp.sum(slot_impulse(c, pn, pt), axis=0) / mass[:, None]
    dw = -jnp.sum(pt, axis=0) / (q * mass * radius)
    return dv, dw


def step(scene: Scene, params: Params, state: State, solver: Solver):
    """Advance ``state`` by one step of ``solver.dt``; returns (state, info).

    ``info``: ``n_contacts`` (contacts carrying an impulse), ``max_overlap`` (m,
    at the start of the step), ``residual`` (largest velocity correction of the
    last sweep, m/s: the max norm over contacts), ``sweeps`` (sweeps done),
    ``overflow`` (bit mask of ``jaxgran.OVERFLOW_*``; nonzero means contacts may
    have been missed: redo the step with a larger cache), ``rebuilt``.
    If ``state.contacts`` is None it is allocated (concrete values only).
    Composes with ``jit`` (``solver`` static) and ``vmap``.  Concrete inputs
    are checked as ``jaxgran.check`` does; under a trace only types and shapes
    are (not values: NaN, ranges, walls) -- ``jaxgran.check`` returns those.
    """
    scene, params, state = prepare(scene, params, state, solver)
    state = ensure_cache(scene, state, solver)
    new_state, info, _ = _step_jit(scene, params, state, solver, friction_on(solver, params), ())
    return new_state, info


_step_jit = jax.jit(advance, static_argnums=(3, 4, 5))

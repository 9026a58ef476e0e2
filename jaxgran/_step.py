"""One contact-dynamics step: ``step`` and the pure step every run is made of
(``advance``), in its named stages -- contacts prepared (``prepare_contacts``),
impulses solved (``solve_impulses``), state advanced (``advance_state``), records
taken (``_record.step_observables``) -- the contact cache it needs
(``init_contacts``) and whether friction is compiled in (``friction_on``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _active, _contacts, _native
from ._contacts import ContactCache, allocate, rebuild_if_needed, relative_spread
from ._record import step_observables
from ._solver import (Contacts, Solution, compensated, impact_shift, inverse_masses, pair_contacts, two_sum,
                      wall_contacts, warm_start)
from ._types import Params, Scene, Solver, State
from ._validate import is_concrete, prepare

__all__ = ["step", "advance", "prepare_contacts", "free_velocities", "start_velocities", "solve_impulses",
           "advance_state", "Prepared", "init_contacts", "allocate_members", "ensure_cache", "friction_on"]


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
    return state.replace(contacts=allocate_members(scene, state, solver))


def allocate_members(scene: Scene, state: State, solver: Solver, bits: int = 0) -> ContactCache:
    """Contact caches for ``state`` (one member, or a batch with ``x`` (B, N, 2)),
    sized from its concrete positions; with overflow ``bits``, ``state.contacts``
    enlarged where any member overflowed (warm-start impulses carried over).  The
    members of a batch all get the largest capacities over the batch, stacked."""
    n_walls = len(scene.walls.present())
    xs, vs = np.asarray(state.x), np.asarray(state.v)

    def old(cache):
        return dataclasses.replace(cache, overflow=jnp.asarray(int(np.asarray(cache.overflow)) | bits, jnp.int32))

    if xs.ndim == 2:
        return allocate(xs, scene.radius, n_walls, solver, old=old(state.contacts) if bits else None, v=vs)
    if bits:
        olds = [old(jax.tree_util.tree_map(lambda a: np.asarray(a)[b], state.contacts)) for b in range(len(xs))]
        first = list(range(len(xs)))
    else:
        # a grid over parameters starts its members from one state: size and build each
        # distinct state once (host sizing and a build each, per member before)
        seen = {}
        first = [seen.setdefault((x.tobytes(), v.tobytes()), b) for b, (x, v) in enumerate(zip(xs, vs))]
        olds = [None] * len(xs)
    distinct = sorted(set(first))
    trial = [allocate(xs[b], scene.radius, n_walls, solver, old=olds[b], v=vs[b]) for b in distinct]
    fixed = solver.replace(
        skin=max(c.skin for c in trial), max_neighbors=max(c.max_neighbors for c in trial),
        max_per_cell=max(c.max_per_cell for c in trial), max_colors=max(c.max_colors for c in trial),
        colouring="lattice" if any(c.colouring == "lattice" for c in trial) else "greedy")
    built = {b: allocate(xs[b], scene.radius, n_walls, fixed, old=olds[b]) for b in distinct}
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[built[f] for f in first])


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


class Prepared(NamedTuple):
    """A step's contacts, prepared at its start (``prepare_contacts``)."""
    cache: ContactCache      # the neighbour list, rebuilt if the particles moved far enough
    rebuilt: jax.Array       # whether it was
    pairs: Contacts          # pair slots (C, N)
    walls: Contacts | None   # wall slots (W, N); None in a scene without walls
    warm: tuple              # warm-start impulses (pn, pt, wall_pn, wall_pt) of the slots that take part


def prepare_contacts(scene: Scene, params: Params, state: State, solver: Solver, friction: bool) -> Prepared:
    """Stage 1: the neighbour list (rebuilt if needed), every slot's geometry and
    velocity targets, and the warm start (last step's impulses of lasting contacts)."""
    x, v, omega = state.x, state.v, state.omega
    dt = solver.dt
    n_walls = len(scene.walls.present())
    radius, mass, q = scene.radius, scene.mass, scene.q
    cache, rebuilt = rebuild_if_needed(state.contacts, x, radius, n_walls)
    v_rest = resting_speed(scene, solver)
    pairs = pair_contacts(cache, x, v, omega, radius, mass, q, params, dt, v_rest)
    walls = (wall_contacts(scene.walls, cache.skin, x, cache.x_lo, v, omega, radius, mass, q, params, dt, v_rest,
                           scene.gravity) if n_walls else None)
    keep = lambda c, arr, on=True: jnp.where(c.valid, arr, 0) if on else jnp.zeros_like(arr)
    warm = (keep(pairs, cache.pn), keep(pairs, cache.pt, friction))
    warm = warm + ((keep(walls, cache.wall_pn), keep(walls, cache.wall_pt, friction)) if n_walls
                   else (cache.wall_pn, cache.wall_pt))
    return Prepared(cache, rebuilt, pairs, walls, warm)


def resting_speed(scene: Scene, solver: Solver) -> float:
    """m/s: an approach slower than two steps of free fall is resting, not an impact."""
    return 2.0 * math.hypot(*scene.gravity) * solver.dt


def free_velocities(scene: Scene, state: State, solver: Solver):
    """The velocities at the end of the step in free flight, m/s."""
    v = state.v
    if any(g != 0.0 for g in scene.gravity):
        v = v + jnp.asarray(scene.gravity, v.dtype) * solver.dt
    return v


def start_velocities(scene: Scene, state: State, solver: Solver, friction: bool, prep: Prepared):
    """(v0, omega0): free flight over the step, plus the warm-start impulses."""
    inv_m, inv_i = inverse_masses(scene.mass, scene.radius, scene.q)
    dv, dw = warm_start(prep.pairs, prep.walls, prep.warm, inv_m, inv_i, scene.radius)
    return free_velocities(scene, state, solver) + dv, (state.omega + dw if friction else state.omega)


def solve_impulses(scene: Scene, params: Params, state: State, solver: Solver, friction: bool,
                   prep: Prepared) -> Solution:
    """Stage 2: the warm start and the Gauss-Seidel sweeps, and the impacts' shift
    (``Solution.shift``): by the compiled loop over the listed contacts (``Solver.kernel``
    "numba", ``_native``), or from the start velocities (``start_velocities``) by the
    vectorised passes over the particles that take part when they fit ``Solver.compact``
    (``_active.solve``)."""
    if _native.kernel_for(solver) == "numba":
        # the loop computes the listed pairs' slots itself: ``prep.pairs`` is then computed
        # only where a record asks for it (XLA drops it otherwise)
        cache = prep.cache
        sol, impact, overlap = _native.gauss_seidel_at(
            free_velocities(scene, state, solver), state.omega, cache.partner, state.x,
            cache.x_lo if compensated(state.x) else None, state.v, prep.walls,
            (cache.pn, cache.pt) + prep.warm[2:], params, scene.mass, scene.radius, scene.q, solver.sweeps,
            solver.tol, friction, solver.overlap_relax, solver.dt, resting_speed(scene, solver))
        sol = sol._replace(pair_impact=impact, pair_overlap=overlap)
    else:
        v0, w0 = start_velocities(scene, state, solver, friction, prep)
        sol = _active.solve(v0, w0, prep.pairs, prep.walls, prep.warm, params, scene.mass, scene.radius, scene.q,
                            solver.sweeps, solver.tol, friction, solver.overlap_relax, solver.dt, solver.accelerate,
                            _active.capacity(solver.compact, state.x.shape[0], solver.sweeps),
                            _active.screen_margin(scene.gravity, scene.radius))
        sol = sol._replace(shift=impact_shift(prep.pairs, prep.walls, sol.impulses, inverse_masses(
            scene.mass, scene.radius, scene.q)[0], solver.dt))
    return sol if friction else sol._replace(omega=state.omega)


def advance_state(scene: Scene, state: State, solver: Solver, prep: Prepared, sol: Solution):
    """Stage 3: positions at the end of the step (impacts at their time of impact,
    the overlap correction), the cache for the next step (lasting contacts' impulses
    kept for its warm start) and the step's ``info``."""
    x, dt = state.x, solver.dt
    pairs, walls, cache = prep.pairs, prep.walls, prep.cache
    pn, pt, wall_pn, wall_pt = sol.impulses
    # impacts happen at their time of impact tau inside the step, not at its middle (sol.shift)
    move = 0.5 * dt * (state.v + sol.vel) + sol.shift + dt * sol.v_split
    if compensated(x):
        x_new, x_lo = two_sum(x, move + cache.x_lo)
    else:
        x_new, x_lo = x + move, cache.x_lo

    moved = relative_spread(x_new - x)                    # relative motion, as for the rebuild
    overflow = cache.overflow | jnp.where(moved > (0.5 * cache.skin) ** 2, _contacts.OVERFLOW_SKIN, 0)
    # warm start lasting contacts only: an impact does not repeat in the next step
    keep = lambda c, imp: jnp.where(c.impact, 0, imp)
    impact = pairs.impact if sol.pair_impact is None else sol.pair_impact
    cache = dataclasses.replace(
        cache, pn=jnp.where(impact, 0, pn), pt=jnp.where(impact, 0, pt), x_lo=x_lo,
        overflow=overflow.astype(jnp.int32),
        wall_pn=keep(walls, wall_pn) if walls is not None else wall_pn,
        wall_pt=keep(walls, wall_pt) if walls is not None else wall_pt)
    new_state = State(x=x_new, v=sol.vel, omega=sol.omega, t=state.t + dt, contacts=cache)

    # every candidate counts, also those the velocity solve leaves out this step
    overlap = (jnp.max(jnp.where(pairs.near, -pairs.gap, 0), initial=0.0) if sol.pair_overlap is None
               else sol.pair_overlap)
    n_contacts = jnp.sum(pn > 0, dtype=jnp.int32) // 2
    if walls is not None:
        overlap = jnp.maximum(overlap, jnp.max(jnp.where(walls.near, -walls.gap, 0), initial=0.0))
        n_contacts = n_contacts + jnp.sum(wall_pn > 0, dtype=jnp.int32)
    info = {
        "n_contacts": n_contacts,
        "max_overlap": jnp.maximum(overlap, 0),
        "residual": sol.residual,
        "sweeps": sol.sweeps,
        "swept": sol.swept,
        "overflow": overflow.astype(jnp.int32),
        "rebuilt": prep.rebuilt,
    }
    return new_state, info


def advance(scene: Scene, params: Params, state: State, solver: Solver, friction: bool, record: tuple):
    """One step as its four stages -- contacts prepared, impulses solved, state advanced,
    records taken; returns (state, info, per-step observables)."""
    prep = prepare_contacts(scene, params, state, solver, friction)
    sol = solve_impulses(scene, params, state, solver, friction, prep)
    new_state, info = advance_state(scene, state, solver, prep, sol)
    obs = step_observables(record, scene, prep.pairs, prep.walls, *sol.impulses)
    return new_state, info, obs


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

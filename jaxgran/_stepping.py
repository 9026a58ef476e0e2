"""Time stepping: ``step`` (one step), ``rollout`` (a pure, fixed-length scan that
``jit``, ``vmap`` and ``grad`` compose on) and ``simulate`` (the driver: chunks,
progress, overflow handling, argument checks).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import _contacts
from . import _progress, _run
from ._accuracy import warn_if_inaccurate
from ._contacts import ContactCache, allocate, describe_overflow, rebuild_if_needed, relative_spread
from ._record import accumulate, contact_rows, empty_bins, join_contact_rows, record_overflow, step_observables
from ._solver import compensated, gauss_seidel, pair_contacts, slot_impulse, two_sum, wall_contacts
from ._types import Params, Scene, Solver, State
from ._validate import check_t_end, is_concrete, prepare

__all__ = ["step", "rollout", "simulate", "init_contacts", "friction_on", "ContactOverflowError"]


def _normalise_record(record) -> tuple:
    """``record`` normalised (``_run.normalise_record``); ValueError for what CD does not record."""
    return _run.normalise_record(record, lacks=_run.CD_LACKS, engine="the CD engine (jaxgran.simulate)")


class ContactOverflowError(RuntimeError):
    """A contact buffer overflowed and could not be enlarged enough."""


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


def _ensure_cache(scene, state, solver):
    # another engine's state (the ED engine's EDState) carries no contact cache: build one
    if isinstance(state.contacts, ContactCache):
        return state
    if not is_concrete((state.x, scene.radius)):
        raise ValueError(
            "state.contacts is None inside a trace: call jaxgran.init_contacts(scene, state, solver) "
            "outside jit/vmap/grad first (it sizes the contact buffers from concrete positions)")
    return init_contacts(scene, state, solver)


def _step(scene: Scene, params: Params, state: State, solver: Solver, friction: bool, record: tuple):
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
    state = _ensure_cache(scene, state, solver)
    new_state, info, _ = _step_jit(scene, params, state, solver, friction_on(solver, params), ())
    return new_state, info


_step_jit = jax.jit(_step, static_argnums=(3, 4, 5))


def _interval(scene, params, state, solver, friction, record, k):
    """k steps accumulating the binned observables; returns (state, info, bins)."""
    def body(carry, _):
        st, bins, worst = carry
        st, info, obs = _step(scene, params, st, solver, friction, record)
        worst = {
            "overflow": worst["overflow"] | info["overflow"],
            "max_overlap": jnp.maximum(worst["max_overlap"], info["max_overlap"]),
            "residual": jnp.maximum(worst["residual"], info["residual"]),
            "n_contacts": info["n_contacts"],
            "sweeps": worst["sweeps"] + info["sweeps"],
        }
        return (st, accumulate(bins, obs), worst), None

    z = jnp.zeros((), state.x.dtype)
    worst0 = {"overflow": jnp.zeros((), jnp.int32), "max_overlap": z, "residual": z,
              "n_contacts": jnp.zeros((), jnp.int32), "sweeps": jnp.zeros((), jnp.int32)}
    bins0 = empty_bins(record, scene, state.x.dtype, state.contacts)
    (state, bins, worst), _ = jax.lax.scan(body, (state, bins0, worst0), None, length=k)
    if "contacts" in record:
        worst = dict(worst, overflow=worst["overflow"] | record_overflow(bins))
    return state, worst, bins


def rollout(scene: Scene, params: Params, state: State, solver: Solver, n_steps: int, *,
            record: tuple = (), every: int | None = None, checkpoint: bool = True):
    """A pure, fixed-length run of ``n_steps``: (final_state, records, info).

    ``info``: ``overflow`` (OR of every step's bits), ``max_overlap`` (m) and
    ``residual`` (m/s), the worst over the run, ``n_contacts`` at the end and
    ``mean_sweeps`` (sweeps per step; below ``solver.sweeps`` when ``tol`` stops early).

    The function to ``jit``, ``vmap`` (over ``params`` and ``state``) and
    differentiate (``jax.grad``).  ``state.contacts`` must be allocated
    (``init_contacts``) and ``info['overflow']`` checked by the caller
    (``simulate`` does both).  ``every`` (steps) is the recording interval and
    must divide ``n_steps``; ``record`` names what is recorded (see
    ``simulate``): records hold the per-interval bins, (K, ...), and for
    ``"contacts"`` the fixed-capacity tables of ``jaxgran._record`` (a dict
    of (K, N, M...) arrays, active where ``partner < N``), which
    ``simulate`` compacts into the flat ``contact_*`` arrays.  ``checkpoint`` rematerialises each recording interval in the
    backward pass, so gradient memory grows with the number of intervals, not
    steps.  Static: ``solver``, ``n_steps``, ``record``, ``every``.
    Concrete inputs are checked as ``jaxgran.check`` does; under ``jit``/
    ``vmap``/``grad`` only types and shapes are (not values: NaN, ranges,
    particles outside the walls) -- call ``jaxgran.check`` for those.
    """
    scene, params, state = prepare(scene, params, state, solver)
    record = _normalise_record(record)
    every = n_steps if every is None else every
    if n_steps % every:
        raise ValueError(f"every = {every} steps must divide n_steps = {n_steps}")
    friction = friction_on(solver, params)
    if not isinstance(state.contacts, ContactCache):
        raise ValueError("rollout needs state.contacts to be a ContactCache: call "
                         "jaxgran.init_contacts(scene, state, solver) first")

    def interval(st, _):
        st, worst, bins = _interval(scene, params, st, solver, friction, record, every)
        out = dict(bins)
        if "states" in record:
            out.update(x=st.x, v=st.v, omega=st.omega, t=st.t)
        return st, (out, worst)

    if checkpoint:
        interval = jax.checkpoint(interval)
    final, (rec, worst) = jax.lax.scan(interval, state, None, length=n_steps // every)
    info = {"overflow": _or_reduce(worst["overflow"]),
            "max_overlap": jnp.max(worst["max_overlap"]), "residual": jnp.max(worst["residual"]),
            "n_contacts": worst["n_contacts"][-1], "mean_sweeps": jnp.sum(worst["sweeps"]) / max(n_steps, 1)}
    return final, rec, info


def _or_reduce(a):
    return jax.lax.reduce(a, jnp.zeros((), a.dtype), jax.lax.bitwise_or, tuple(range(a.ndim)))


_rollout_jit = jax.jit(rollout, static_argnames=("solver", "n_steps", "record", "every", "checkpoint"))


def simulate(scene: Scene, params: Params, state: State, solver: Solver, t_end: float, *,
             record=("states",), every: float | None = None, progress: bool | None = None,
             chunk_steps: int | None = None, max_regrow: int = 6,
             checkpoint=None, checkpoint_every: float = 600.0):
    """Run the contact-dynamics solver from ``state.t`` to ``t_end``.

    Args:
      record: names of what to record (only those are computed):
        ``"states"``: x, v, omega at t0 and every ``every`` s (``records['t']``);
        ``"impacts"``: per-particle impact counts per interval (K, N) -- an impact
          is a contact that closes with an approach speed above two steps of free
          fall (the ED engine's collision; lasting contacts do not count);
        ``"impulse"``: per-particle sums of |dP_n| per interval (K, N), kg m/s;
        ``"wall_impulse"``: impulse exerted by the particles on each wall per
          interval (K, 4, 2), walls ordered left, right, bottom, top.
        ``"contacts"``: every contact (pair i < j, or particle-wall) that carried
          an impulse in an interval, with its normal and its normal and
          tangential impulse summed over the interval's steps (lasting contacts
          included: a resting sphere's weight is in it), as the flat
          ``contact_*`` arrays of ``jaxgran._run.CONTACT_KEYS`` (docs/outputs.md).
          Its table holds ``max_neighbors`` partners per particle and interval;
          more regrows the neighbour list and redoes the chunk.
      every: recording interval in s, a multiple of ``solver.dt`` (None: one
        interval, the whole run).  Bins cover [t0 + k every, t0 + (k+1) every).
      progress: a progress bar with the ETA (``tqdm.auto``: a widget in Jupyter,
        stderr elsewhere), advanced after each chunk; True: from the start,
        None: once the run has taken 2 s, False: none.  It moves once per
        chunk, and a chunk holds whole recording intervals: with ``every=None``
        the run is one interval, so set ``every`` for a moving bar.
      chunk_steps: steps per compiled chunk (rounded to whole intervals).  None:
        sized so that a chunk takes about a second: it starts at
        min(2000, 512000 / N) steps and, timed on its second chunk, changes at
        most once by a power of two (each new length compiles once; results are
        bit-identical whatever the chunking).  After
        each chunk the overflow bits are checked and, on overflow, the chunk is
        redone from its start with larger buffers (up to ``max_regrow`` times).
        At each chunk's start, if the fastest particle would need a skin above
        ``SUBSTEP_SKIN`` largest radii (three steps of its flight), the chunk runs
        with each step split into the fewest sub-steps that bring it under
        (a 100 m/s sphere at dt = 1e-5 s: 6 sub-steps); ordinary flows run one.
      checkpoint: a path: after a chunk, when ``checkpoint_every`` seconds of
        wall-clock time have passed since the last write, and at the end, the
        state (with its contact cache) is written there atomically by
        ``jaxgran.io.save_checkpoint`` (meta: ``t``, ``t_end``, ``dt``, the jax
        version, the dtype).  ``load_checkpoint`` and ``simulate`` to the same
        ``t_end`` finish the run.  The checkpoint holds no records: the resumed
        run records from the checkpoint's time on.

    Warns ``jaxgran.AccuracyWarning`` once, with the fix, when the run's largest
    overlap exceeded ``jaxgran.OVERLAP_WARN`` (0.05) of the smallest diameter,
    or when sub-steps or regrowths were needed.

    Concrete inputs are checked (see ``jaxgran.check``); ints and lists are
    converted to the float dtype of ``state.x``.

    Returns (final_state, records): records is a dict of NumPy arrays, with
    ``t`` and ``t_bins`` and the requested fields, plus ``info``
    (``max_overlap``, the worst overlap in m, and ``wall_time_s``, as for every
    engine; ``max_residual`` in m/s, ``regrowths``, ``max_substeps`` (the most
    sub-steps per step) and ``mean_sweeps`` per step); the layout is
    ``jaxgran._run``'s, the same as ``jaxgran.ed.simulate``'s.  ``final_state.t`` is a float64 NumPy scalar, counted in steps
    (see below), ``final_state.contacts`` the contact cache.

    Resuming is exact: ``simulate`` from 0 to t2 and ``simulate`` from 0 to t1
    followed by ``simulate`` from its final state (in memory, or through
    ``jaxgran.io.save_checkpoint``/``load_checkpoint``) to t2 give bit-identical
    final states and records over [t1, t2) -- with the same ``solver`` (dt
    included), ``params``, device and jax version, and t1 a multiple of
    ``every`` (whatever ``chunk_steps``).  The clock counts steps: when the
    start time is a whole number n0 of steps, times are (n0 + k) dt in
    float64.  One exception: if a buffer overflows after t1 in the chunk that
    spans t1, the uninterrupted run regrows from that chunk's start and the
    resumed run from t1, so the two differ (``records['info']['regrowths']``
    says whether it happened).
    """
    scene, params, state = prepare(scene, params, state, solver)
    check_t_end(state, t_end)
    record = _normalise_record(record)
    grid = _run.time_grid(state.t, t_end, every, dt=solver.dt)
    clock, k_every, n_int, n_steps = grid.time_at, grid.per_interval, grid.n_intervals, grid.n_ticks
    state = _ensure_cache(scene, state, solver)
    # decide the effects while the parameters are still concrete
    solver = solver.replace(friction=friction_on(solver, params))
    # strong-typed leaves: a Python float and an array of a parameter compile alike
    dtype = jnp.asarray(state.x).dtype
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), params)
    state = state.replace(t=jnp.asarray(state.t, dtype))
    n_int = n_steps // k_every if n_steps else 0
    pacer = _pacer(chunk_steps, k_every, len(np.asarray(scene.radius)))
    if checkpoint is not None:
        checkpoint = _checkpointer(checkpoint, checkpoint_every, clock, k_every, float(t_end), solver.dt, dtype)
    bar = _progress.bar(n_steps, progress, desc="jaxgran.simulate", unit="step")
    wall_start = time.perf_counter()
    chunks, regrow, done, sweeps_done = [], 0, 0, 0.0
    start_state = state
    worst_overlap, worst_res = 0.0, 0.0
    n_walls = len(scene.walls.present())
    subs, most_subs, sub_steps, floor = 1, 1, 0, 1
    while done < n_int:
        k = min(pacer.size, n_int - done)
        # a particle fast enough to need a skin above one radius is met by sub-steps,
        # not by a skin that would put the whole pile into every neighbour list
        m = max(floor, _substeps(start_state.v, scene.radius, solver.dt))
        if m != subs:
            subs = m
            start_state = start_state.replace(contacts=allocate(
                start_state.x, scene.radius, n_walls, solver.replace(dt=solver.dt / m), v=start_state.v))
        most_subs = max(most_subs, subs)
        sub = solver if subs == 1 else solver.replace(dt=solver.dt / subs)
        pacer.start()
        st, rec, info = _rollout_jit(scene, params, start_state, sub, k * k_every * subs,
                                     record=record, every=k_every * subs, checkpoint=False)
        bits = int(info["overflow"])
        if bits:
            regrow += 1
            if regrow > max_regrow:
                raise ContactOverflowError(
                    f"contact buffers overflowed ({describe_overflow(bits)}) {regrow} times; set "
                    "Solver.max_neighbors/max_per_cell/max_colors larger, or reduce dt")
            # particles that sped up during the chunk (a pile starting to fall) set
            # the sub-steps of its retry
            floor = max(subs, _substeps(st.v, scene.radius, solver.dt))
            if floor > subs:
                continue
            old = _with_overflow(start_state.contacts, bits)
            start_state = start_state.replace(contacts=allocate(
                start_state.x, scene.radius, n_walls, sub, old=old, v=start_state.v))
            continue
        sweeps_done += float(info["mean_sweeps"]) * k * k_every * subs
        sub_steps += k * k_every * subs
        worst_overlap = max(worst_overlap, float(info["max_overlap"]))
        worst_res = max(worst_res, float(info["residual"]))
        rec = jax.tree_util.tree_map(np.asarray, rec)
        if "contacts" in record:   # compacted per chunk: the fixed-capacity tables stay small on the host
            rec["contacts"] = contact_rows(rec["contacts"], done, scene.walls.present(), dtype)
        chunks.append(rec)
        start_state, floor = st, 1
        done += k
        pacer.done(k, n_int - done)
        bar.update(k * k_every)
        if checkpoint is not None and done < n_int:
            checkpoint(start_state, done, final=False)
    bar.close()
    # the clock from the step count, not from float32 sums of dt
    start_state = start_state.replace(t=np.float64(clock(n_steps)))
    if checkpoint is not None:
        checkpoint(start_state, n_int, final=True)
    info = {"max_overlap": worst_overlap, "wall_time_s": time.perf_counter() - wall_start,
            "max_residual": worst_res, "regrowths": regrow, "mean_sweeps": sweeps_done / max(sub_steps, 1),
            "max_substeps": most_subs}
    warn_if_inaccurate(info, scene.radius, solver.dt)
    states, bins = _run.join_chunks(chunks, record, state, scene.radius.shape[0])
    contacts = join_contact_rows([c["contacts"] for c in chunks], dtype) if "contacts" in record else None
    return start_state, _run.assemble(record, grid.edges(), info, states=states, bins=bins, contacts=contacts)


def _pacer(chunk_steps, k_every, n):
    """Chunk lengths in recording intervals (see ``simulate``'s ``chunk_steps``)."""
    if chunk_steps is None:
        return _progress.Pacer(max(1, min(2000, 512000 // max(n, 1)) // k_every), compiles=True)
    if isinstance(chunk_steps, bool) or not isinstance(chunk_steps, (int, np.integer)) or chunk_steps < 1:
        raise ValueError(f"chunk_steps must be an int >= 1 or None, got {chunk_steps!r}")
    return _progress.Pacer(max(1, int(chunk_steps) // k_every), compiles=True, fixed=True)


SUBSTEP_SKIN = 1.0
"""Largest skin, in units of the largest radius, that a fast particle may demand
(three steps of its flight) before ``simulate`` splits each step into sub-steps."""


def _substeps(v, radius, dt) -> int:
    """Sub-steps per step so that three sub-steps of the fastest particle fit in
    SUBSTEP_SKIN largest radii (1 for any ordinary flow)."""
    vmax = float(np.max(np.linalg.norm(np.asarray(v, float), axis=-1), initial=0.0))
    need = 3.0 * vmax * dt / (SUBSTEP_SKIN * float(np.max(np.asarray(radius, float))))
    return max(1, int(math.ceil(need - 1e-9)))


def _checkpointer(path, every_s, clock, k_every, t_end, dt, dtype):
    """A function (state, intervals done, final) that writes a checkpoint when due."""
    from .io import save_checkpoint

    path = os.fspath(path)
    if not every_s >= 0:
        raise ValueError(f"checkpoint_every must be >= 0 s (wall-clock time), got {every_s!r}")
    last = [time.monotonic()]

    def write(state, done, final):
        if final or time.monotonic() - last[0] >= every_s:
            t = np.float64(clock(done * k_every))
            meta = {"t": float(t), "t_end": t_end, "dt": dt, "jax_version": jax.__version__,
                    "dtype": str(dtype), "complete": final}
            save_checkpoint(path, state.replace(t=t), meta)
            last[0] = time.monotonic()
    return write


def _with_overflow(cache, bits):
    return dataclasses.replace(cache, overflow=jnp.asarray(int(cache.overflow) | bits, jnp.int32))

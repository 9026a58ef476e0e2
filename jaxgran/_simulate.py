"""``simulate``: the host driver of a contact-dynamics run -- chunks of ``rollout``,
progress, overflow detection and regrowth, sub-steps for violent particles,
checkpoints, argument checks and the records' assembly.
"""

from __future__ import annotations

import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import _progress, _run
from ._accuracy import warn_if_inaccurate
from ._contacts import describe_overflow
from ._record import contact_rows, join_contact_rows
from ._rollout import normalise_record, rollout_jit
from ._step import allocate_members, ensure_cache, friction_on
from ._types import Params, Scene, Solver, State
from ._validate import check_t_end, prepare

__all__ = ["simulate", "ContactOverflowError"]


class ContactOverflowError(RuntimeError):
    """A contact buffer overflowed and could not be enlarged enough."""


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
    or when sub-steps were needed (regrowths are counted in ``info``, not warned).

    Concrete inputs are checked (see ``jaxgran.check``); ints and lists are
    converted to the float dtype of ``state.x``.

    Returns (final_state, records): records is a dict of NumPy arrays, with
    ``t`` and ``t_bins`` and the requested fields, plus ``info``
    (``max_overlap``, the worst overlap in m, and ``wall_time_s``, as for every
    engine; ``max_residual`` in m/s, ``regrowths``, ``max_substeps`` (the most
    sub-steps per step), ``mean_sweeps`` per step and ``mean_swept``, the particles
    the sweeps ran over per step: N dense, fewer with ``Solver.compact``); the layout is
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
    record = normalise_record(record)
    grid = _run.time_grid(state.t, t_end, every, dt=solver.dt)
    clock, k_every, n_int, n_steps = grid.time_at, grid.per_interval, grid.n_intervals, grid.n_ticks
    state = ensure_cache(scene, state, solver)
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
    chunks, regrow, done, sweeps_done, swept = [], 0, 0, 0.0, 0.0
    start_state = state
    worst_overlap, worst_res = 0.0, 0.0
    subs, most_subs, sub_steps, floor = 1, 1, 0, 1
    while done < n_int:
        k = min(pacer.size, n_int - done)
        # a particle fast enough to need a skin above one radius is met by sub-steps,
        # not by a skin that would put the whole pile into every neighbour list
        m = max(floor, _substeps(start_state.v, scene.radius, solver.dt))
        if m != subs:
            subs = m
            start_state = start_state.replace(contacts=allocate_members(scene, start_state, solver.replace(dt=solver.dt / m)))
        most_subs = max(most_subs, subs)
        sub = solver if subs == 1 else solver.replace(dt=solver.dt / subs)
        pacer.start()
        st, rec, info = rollout_jit(scene, params, start_state, sub, k * k_every * subs,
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
            start_state = start_state.replace(contacts=allocate_members(scene, start_state, sub, bits))
            continue
        sweeps_done += float(info["mean_sweeps"]) * k * k_every * subs
        swept += float(info["mean_swept"]) * k * k_every * subs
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
            "mean_swept": swept / max(sub_steps, 1),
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


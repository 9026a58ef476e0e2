"""``rollout``: a pure, fixed-length run of contact-dynamics steps, the function that
``jit``, ``vmap`` and ``grad`` compose on; records accumulate per recording interval.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _run
from ._contacts import ContactCache
from ._record import accumulate, empty_bins, record_overflow
from ._step import advance, friction_on
from ._types import Params, Scene, Solver, State
from ._validate import prepare

__all__ = ["rollout", "rollout_jit", "normalise_record"]


def normalise_record(record) -> tuple:
    """``record`` normalised (``_run.normalise_record``); ValueError for what CD does not record."""
    return _run.normalise_record(record, lacks=_run.CD_LACKS, engine="the CD engine (jaxgran.simulate)")


def _interval(scene, params, state, solver, friction, record, k):
    """k steps accumulating the binned observables; returns (state, info, bins)."""
    def body(carry, _):
        st, bins, worst = carry
        st, info, obs = advance(scene, params, st, solver, friction, record)
        worst = {
            "overflow": worst["overflow"] | info["overflow"],
            "max_overlap": jnp.maximum(worst["max_overlap"], info["max_overlap"]),
            "residual": jnp.maximum(worst["residual"], info["residual"]),
            "n_contacts": info["n_contacts"],
            "sweeps": worst["sweeps"] + info["sweeps"],
            "swept": worst["swept"] + info["swept"].astype(z.dtype),   # a float: N x steps outgrows int32
        }
        return (st, accumulate(bins, obs), worst), None

    z = jnp.zeros((), state.x.dtype)
    worst0 = {"overflow": jnp.zeros((), jnp.int32), "max_overlap": z, "residual": z,
              "n_contacts": jnp.zeros((), jnp.int32), "sweeps": jnp.zeros((), jnp.int32),
              "swept": z}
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
    ``mean_sweeps`` (sweeps per step; below ``solver.sweeps`` when ``tol`` stops early) and
    ``mean_swept`` (particles the sweeps ran over per step: N when solved dense, fewer
    in the small system of ``Solver.compact``, both when a step fell back).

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
    record = normalise_record(record)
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
            "n_contacts": worst["n_contacts"][-1], "mean_sweeps": jnp.sum(worst["sweeps"]) / max(n_steps, 1),
            "mean_swept": jnp.sum(worst["swept"]) / max(n_steps, 1)}
    return final, rec, info


def _or_reduce(a):
    return jax.lax.reduce(a, jnp.zeros((), a.dtype), jax.lax.bitwise_or, tuple(range(a.ndim)))


rollout_jit = jax.jit(rollout, static_argnames=("solver", "n_steps", "record", "every", "checkpoint"))

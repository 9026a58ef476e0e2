"""``jaxgran.ed.sweep``: a parameter (and seed) grid run by the event-driven engine,
one member per worker of a ``concurrent.futures`` executor, with the CD sweep's
arguments and ``SweepResult`` so that CD and ED grids compare point by point."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import time

import numpy as np

from .. import _progress, _run
from .._types import Params, Scene, State
from .._validate import check_t_end
from ..sweeps import SweepResult, batch_members, normalise_observe, observe_records, record_for

__all__ = ["sweep"]


def _host_scene(scene: Scene) -> Scene:
    # NumPy leaves pickle small and load in a worker without touching a JAX device
    return scene.replace(radius=np.asarray(scene.radius, np.float64), mass=np.asarray(scene.mass, np.float64))


def run_member(scene, params, x, v, omega, t, t_end, record, every, observe, ed_kw):
    """One member (in a worker): ``ed.simulate`` and its observables.
    Returns (observed, (x, v, omega) final, info)."""
    from ._simulate import simulate
    state = State(x=x, v=v, omega=omega, t=float(t))
    final, rec = simulate(scene, params, state, t_end, record=record, every=every, progress=False, **ed_kw)
    return (observe_records(rec, scene, observe), (np.asarray(final.x), np.asarray(final.v),
                                                   np.asarray(final.omega)), rec["info"])


def _default_executor():
    # spawn, not fork: the parent may hold JAX's threads, which a fork would copy half-alive
    return concurrent.futures.ProcessPoolExecutor(max_workers=os.cpu_count() or 1,
                                                  mp_context=multiprocessing.get_context("spawn"))


def sweep(scene: Scene, params, state: State, t_end: float, *, seeds=None, observe=("states",),
          every: float | None = None, progress: bool | None = None, executor=None, tc=1e-5,
          tc_smooth=None, max_events=None, min_dt=1e-12) -> SweepResult:
    """Run every member of a parameter (and seed) grid by the event-driven engine.

    The arguments and the result are ``jaxgran.sweep``'s (no solver: ``tc``,
    ``tc_smooth``, ``max_events``, ``min_dt`` are ``jaxgran.ed.simulate``'s):
    ``params`` a batched ``Params`` or ``jaxgran.grid``'s (params, coords);
    ``state`` one State, or a stacked State with ``seeds``; ``observe`` names
    from ``jaxgran.sweeps.OBSERVABLES``.  Each member is one ``ed.simulate``
    call, its observables computed in the worker, so only those travel back.

    executor: any ``concurrent.futures.Executor``; None: a process pool of one
      worker per CPU core (spawned; each loads numba's cached kernels once),
      closed at the end.  The workers are spawned and import the main
      module: a script must keep its top-level work under
      ``if __name__ == "__main__":`` (a notebook kernel needs no guard).
      To go past one machine pass a cluster's executor,
      e.g. Dask's ``distributed.Client(...).get_executor()``, Ray's or
      mpi4py's ``MPIPoolExecutor`` (docs/sweeps.md).  An executor you pass is
      left open.  ED is deterministic: a member equals its single run exactly,
      whichever worker ran it.
    progress: one bar over the members (as ``simulate``'s: True, None, False).
    """
    observe = normalise_observe(observe)
    record = record_for(observe)
    leaves, coords, (xs, vs, ws, ts), b = batch_members(params, state, seeds)
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a jaxgran.Scene, got {type(scene).__name__}")
    if executor is not None and not isinstance(executor, concurrent.futures.Executor):
        raise TypeError(f"executor must be a concurrent.futures.Executor or None, got {type(executor).__name__}")
    if not np.allclose(ts, ts[0], rtol=0, atol=1e-12):
        raise ValueError(f"every member must start at one time, got state.t = {sorted(set(ts.tolist()))}")
    check_t_end(State(x=xs[0], v=vs[0], omega=ws[0], t=float(ts[0])), t_end)
    grid_ = _run.time_grid(float(ts[0]), t_end, every)
    members = [Params(**{f: float(v[i]) for f, v in leaves.items()}) for i in range(b)]
    host = _host_scene(scene)
    ed_kw = dict(tc=tc, tc_smooth=tc_smooth, max_events=max_events, min_dt=min_dt)
    own = executor is None
    pool = _default_executor() if own else executor
    bar = _progress.bar(b, progress, desc="jaxgran.ed.sweep", unit="member")
    wall0 = time.perf_counter()
    try:
        futures = {pool.submit(run_member, host, members[i], np.asarray(xs[i], np.float64),
                               np.asarray(vs[i], np.float64), np.asarray(ws[i], np.float64), ts[i], float(t_end),
                               record, every, observe, ed_kw): i for i in range(b)}
        results = [None] * b
        for fut in concurrent.futures.as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update(1)
    finally:
        bar.close()
        if own:
            pool.shutdown(cancel_futures=True)
    observed = {k: np.stack([np.asarray(r[0][k]) for r in results]) for k in results[0][0]}
    final = State(x=np.stack([r[1][0] for r in results]), v=np.stack([r[1][1] for r in results]),
                  omega=np.stack([r[1][2] for r in results]), t=np.full(b, float(t_end)))
    info = {"wall_time_s": time.perf_counter() - wall0, "engine": "ed",
            "max_overlap": np.array([r[2]["max_overlap"] for r in results]),
            "n_collisions": np.array([r[2]["n_collisions"] for r in results]),
            "member_wall_time_s": np.array([r[2]["wall_time_s"] for r in results])}
    if own:
        info["workers"] = os.cpu_count() or 1
    return SweepResult(coords, final, observed, grid_.edges(), info)

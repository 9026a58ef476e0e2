"""``simulate``: argument checks, output grid, and the call into the event loop."""

from __future__ import annotations

import math
import time

import numpy as np

from .._types import WALL_NAMES, Params, Scene, State
from .. import _progress
from .._validate import check_t_end, prepare
from . import _engine as E
from ._state import EDState

__all__ = ["simulate", "InelasticCollapseError", "EventLimitError", "RECORDS"]

RECORDS = ("states", "impacts", "impulse", "wall_impulse")
MAX_STREAK = 100  # consecutive collisions of one particle < min_dt apart that mean collapse


class InelasticCollapseError(RuntimeError):
    """Infinitely many collisions in finite time: the event loop stopped advancing."""


class EventLimitError(RuntimeError):
    """More than ``max_events`` events were needed to reach ``t_end``."""


def simulate(scene: Scene, params: Params, state: State, t_end, *, tc=1e-5, tc_smooth=None,
             record=("states",), every=None, max_events=None, min_dt=1e-12, progress=None):
    """Event-driven hard-sphere dynamics from ``state.t`` to ``t_end``.

    Disks fly on parabolas under ``scene.gravity`` and collide by the paper's
    law (``jaxgran.collision``): particle pairs with ``params.eps/mu/beta0``,
    walls with ``eps_wall/mu_wall/beta0_wall``.  Params must be scalars.

    tc, tc_smooth: the TC model (Luding & McNamara 1998), s.  A collision
             in which either partner (the particle alone, for a wall) collided
             less than ``tc`` before is elastic: eps -> 1 (also in the Coulomb
             limit), friction acting as usual.  Less than ``tc_smooth`` before,
             it is also smooth (beta0 -> -1) and so dissipates nothing.
             Friction is kept in between because it carries the wall friction
             that brakes the paper's falling pile, where about half of all
             collisions come within 1e-5 s of another (made smooth, the pile
             falls almost freely); but friction alone still collapses a pile
             resting on a floor (tangential impulses at one contact feed the
             normal velocities at the others), which the dissipation-free core
             stops.  ``tc = 1e-5`` s is about the Hertz contact time of mm
             beads at 0.05-0.1 m/s and the CD solver's default step;
             ``tc_smooth`` defaults to tc / 100 and must lie in [0, tc].
             ``tc = 0`` switches the model off.
    record:  names among "states", "impacts", "impulse", "wall_impulse".
    every:   output and bin interval, s; (t_end - t) / every must be an integer.
             None: one interval, the whole run (states at t and t_end), as in
             ``jaxgran.simulate``.
    max_events: raise ``EventLimitError`` beyond this many events (None: no cap).
    progress: a progress bar of simulated time with the ETA (``tqdm.auto``);
             True: from the start, None: once the run has taken 2 s, False:
             none.  The event loop runs in windows of about a second of wall
             time (exact: a run continued from any time is bit-identical; only
             ``max_overlap`` is also sampled at the window ends).
    min_dt:  s; a particle with 100 consecutive collisions each less than
             ``min_dt`` after its previous one is in inelastic collapse:
             ``InelasticCollapseError`` (a RuntimeError) names it and its last
             partner.  So is a loop that stops advancing time.

    Checkpoint and resume: ``final_state.contacts`` is a ``jaxgran.ed.EDState``, the
    engine's own state (each particle at the time of its last event, the cell
    list, the queued events, the collision counts and times the TC model and
    the collapse guard read).  Given a State whose ``contacts`` is an EDState,
    ``simulate`` continues that event sequence instead of predicting afresh,
    so a run 0 -> T1 -> T2 and a run 0 -> T2 give bit-identical final states,
    and records over [T1, T2) that are bit-identical where their output times
    are (``T1 + k every`` and ``0 + (k1 + k) every`` can differ in the last
    bit: choose T1 and every as binary fractions, e.g. multiples of 2**-10 s).
    The EDState must belong to the state: the same N, t and radii, the same
    gravity and walls, and x, v, omega equal to its particles flown to t,
    else ValueError; params, tc, masses and the records may change.  Any other
    ``contacts`` (a CD contact cache) is ignored: a fresh start.

    Returns ``(final_state, records)``: a ``State`` of float64 NumPy arrays at
    ``t_end`` (contacts the EDState) and a dict with, as requested,
      t (K+1,), x (K+1, N, 2), v (K+1, N, 2), omega (K+1, N): states at t;
      t_bins (K+1,): bin edges; bin k is [t_bins[k], t_bins[k+1]);
      impacts (K, N) int: collisions per particle (pair and wall) per bin;
      impulse (K, N): per-particle sum of |dP_n| per bin, kg m/s;
      wall_impulse (K, 4, 2): impulse exerted by the particles on the walls
          left, right, bottom, top (zero where absent) per bin, kg m/s;
    and always n_collisions (pairs), n_wall_collisions, n_cell_crossings,
    n_stale_events, n_tc_collisions (made elastic by the TC model),
    n_tc_smooth_collisions (of those, also smooth), n_events,
    max_overlap (m, largest overlap seen at any event or output time),
    wall_time_s, events_per_second, collisions_per_second (pair + wall).
    A state at a time with a collision shows the velocities just before it.
    The first call in a process also loads (or compiles) the numba kernels,
    which ``wall_time_s`` includes.
    """
    scene, params, state = prepare(scene, params, state, need_solver=False, dtype=np.float64, numpy=True)
    check_t_end(state, t_end)
    law = _scalar_params(params)
    tc, tc_smooth = _check_tc(tc, tc_smooth)
    _check_number("min_dt", min_dt)
    if max_events is not None and (isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer))
                                   or max_events < 0):
        raise ValueError(f"max_events must be an int >= 0 or None, got {max_events!r}")
    record = (record,) if isinstance(record, str) else tuple(record)
    for name in record:
        if name not in RECORDS:
            raise ValueError(f"unknown record {name!r}; choose from {RECORDS}")
    want = {name: name in record for name in RECORDS}

    t0, t_end = float(state.t), float(t_end)
    t_out = _output_times(t0, t_end, every)
    K, n = len(t_out) - 1, np.shape(scene.radius)[0]
    walls = scene.walls
    has_wall = np.array([getattr(walls, w) is not None for w in WALL_NAMES])
    wall_pos = np.array([float(getattr(walls, w) or 0.0) for w in WALL_NAMES])
    gx, gy = (float(g) for g in scene.gravity)
    radius = np.asarray(scene.radius, dtype=float)
    size = 2.0 * radius.max() * (1 + 1e-9)  # cell side: >= every diameter, with a margin for round-off
    fstat = np.zeros(2)
    if isinstance(state.contacts, EDState):
        _check_checkpoint(state.contacts, scene, state, size)
        eng = _unpack(state.contacts, scene)
    else:  # a fresh start (a CD contact cache is ignored)
        eng = _fresh(scene, state, t0, size, wall_pos, has_wall, fstat)
    P = eng[0]

    # unrequested records get dummy arrays that the loop never touches
    out_x = np.zeros((K + 1, n, 2) if want["states"] else (1, 1, 2))
    out_v = np.zeros_like(out_x)
    out_w = np.zeros(out_x.shape[:2])
    impacts = np.zeros((K, n) if want["impacts"] else (1, 1), dtype=np.int64)
    impulse = np.zeros((K, n) if want["impulse"] else (1, 1))
    wall_imp = np.zeros((K, 4, 2) if want["wall_impulse"] else (1, 4, 2))
    istat = np.zeros(7, dtype=np.int64)
    fail = np.zeros(2, dtype=np.int64)
    limit = np.iinfo(np.int64).max if max_events is None else int(max_events)

    start = time.perf_counter()

    def run(t_seg, ox, ov, ow, im, ip, wi):
        return E.run(*eng, gx, gy, wall_pos, has_wall, float(scene.q), law, tc, tc_smooth,
                     float(min_dt), MAX_STREAK, t_seg, size, want["states"], want["impacts"], want["impulse"],
                     want["wall_impulse"], ox, ov, ow, im, ip, wi, limit, istat, fstat, fail)
    status = _run_paced(run, t_out, want, (out_x, out_v, out_w, impacts, impulse, wall_imp), progress)
    wall_time = time.perf_counter() - start
    _raise_on_failure(status, int(fail[0]), int(fail[1]), float(fstat[E.T_FAIL]), tc, min_dt, max_events, t_end)

    x, v = _flown(P[:, E.X:E.Y + 1], P[:, E.VX:E.VY + 1], P[:, E.T], t_end, gx, gy)
    final = State(x=x, v=v, omega=P[:, E.W].copy(), t=np.float64(t_end),
                  contacts=_pack(eng, t_end, size, (gx, gy), walls))

    rec = {"t_bins": t_out.copy()}
    if want["states"]:
        out_x[0], out_v[0], out_w[0] = state.x, state.v, state.omega
        rec.update(t=t_out.copy(), x=out_x, v=out_v, omega=out_w)
    for name, arr in (("impacts", impacts), ("impulse", impulse), ("wall_impulse", wall_imp)):
        if want[name]:
            rec[name] = arr
    n_coll = int(istat[E.N_PAIR] + istat[E.N_WALL])
    rate = (lambda c: c / wall_time) if wall_time > 0 else (lambda c: math.nan)
    rec.update(
        n_collisions=int(istat[E.N_PAIR]), n_wall_collisions=int(istat[E.N_WALL]),
        n_cell_crossings=int(istat[E.N_CROSS]), n_stale_events=int(istat[E.N_STALE]),
        n_tc_collisions=int(istat[E.N_TC]), n_tc_smooth_collisions=int(istat[E.N_SMOOTH]),
        n_events=int(istat[E.N_EVENTS]), max_overlap=float(fstat[E.MAX_OVERLAP]), wall_time_s=wall_time,
        events_per_second=rate(int(istat[E.N_EVENTS])), collisions_per_second=rate(n_coll))
    return final, rec


FINE_UNITS = 256  # a run is cut into at least this many windows' worth of units


def _run_paced(run, t_out, want, arrays, progress):
    """``run`` the event loop over ``t_out`` in windows of about a second each.

    The run is cut into units (each output interval into m equal parts); a
    window covers whole units and may cross output times.  Its times are its
    ends and the output times inside; it records into the rows of the output
    arrays it spans (bins j..j2, states j..j2+1: a state row at a window end
    inside a bin is provisional, overwritten by the window that ends there).
    """
    out_x, out_v, out_w, impacts, impulse, wall_imp = arrays
    K = len(t_out) - 1
    if K == 0:
        return run(t_out, *arrays)
    m = max(1, -(-FINE_UNITS // K))
    frac = np.arange(m) / m
    fine = np.append((t_out[:-1, None] + np.diff(t_out)[:, None] * frac).ravel(), t_out[-1])
    fine[::m] = t_out   # output times exactly
    units = K * m
    pacer = _progress.Pacer(1, compiles=False)
    # counted in units, shown in simulated ms
    bar = _progress.bar(units, progress, desc="jaxgran.ed.simulate", unit="ms",
                        unit_scale=(t_out[-1] - t_out[0]) * 1e3 / units)
    u0, status = 0, E.OK
    while u0 < units:
        u1 = min(units, u0 + pacer.size)
        j, j2 = u0 // m, (u1 - 1) // m
        t_seg = np.concatenate(([fine[u0]], t_out[j + 1:j2 + 1], [fine[u1]]))
        rows = (lambda a, lo, hi, on: a[lo:hi] if on else a)
        pacer.start()
        status = run(t_seg, rows(out_x, j, j2 + 2, want["states"]), rows(out_v, j, j2 + 2, want["states"]),
                     rows(out_w, j, j2 + 2, want["states"]), rows(impacts, j, j2 + 1, want["impacts"]),
                     rows(impulse, j, j2 + 1, want["impulse"]), rows(wall_imp, j, j2 + 1, want["wall_impulse"]))
        pacer.done(u1 - u0, units - u1)
        bar.update(u1 - u0)
        u0 = u1
        if status != E.OK:
            break
    bar.close()
    return status


def _scalar_params(params: Params):
    """(eps, mu, beta0, eps_wall, mu_wall, beta0_wall) as a float64 array."""
    out = []
    for f in ("eps", "mu", "beta0", "eps_wall", "mu_wall", "beta0_wall"):
        a = np.asarray(getattr(params, f), dtype=float)
        if a.ndim:
            raise ValueError(
                f"jaxgran.ed runs one parameter set: Params.{f} must be a scalar, got shape {a.shape} "
                "(loop over the batch instead)")
        out.append(float(a))
    return np.array(out)


def _check_number(name, val):
    if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(val) and val >= 0):
        raise ValueError(f"{name} must be a finite number of seconds >= 0, got {val!r}")
    return float(val)


def _check_tc(tc, tc_smooth):
    tc = _check_number("tc (TC model contact duration)", tc)
    tc_smooth = tc / 100 if tc_smooth is None else _check_number("tc_smooth", tc_smooth)
    if tc_smooth > tc:
        raise ValueError(f"tc_smooth must lie in [0, tc = {tc!r}] s, got {tc_smooth!r}")
    return tc, tc_smooth


def _output_times(t0, t_end, every):
    """Output times t0, t0 + every, ..., t_end (t0 and t_end if every is None)."""
    if every is None:
        return np.array([t0, t_end] if t_end > t0 else [t0])
    if isinstance(every, bool) or not isinstance(every, (int, float, np.floating, np.integer)):
        raise TypeError(f"every must be a number of seconds or None, got {every!r}")
    every = float(every)
    if not (math.isfinite(every) and every > 0):
        raise ValueError(f"every must be a finite number of seconds > 0, got {every!r}")
    ratio = (t_end - t0) / every
    k = round(ratio)
    if abs(ratio - k) > 1e-9:
        raise ValueError(f"(t_end - t) / every must be an integer, got {ratio!r} "
                         f"(t = {t0!r}, t_end = {t_end!r}, every = {every!r})")
    t = t0 + every * np.arange(k + 1)
    t[-1] = t_end
    return t


def _flown(x, v, t_local, t, gx, gy):
    """Positions and velocities (N, 2) flown from the particles' own times t_local to t."""
    s = (t - t_local)[:, None]
    g = np.array([gx, gy])
    return x + (v + 0.5 * g * s) * s, v + g * s


def _fresh(scene, state, t0, size, wall_pos, has_wall, fstat):
    """The engine's arguments for a run that starts at t0: every event predicted afresh."""
    P = _particles(scene, state, t0)
    n = P.shape[0]
    count = np.zeros(n, dtype=np.int64)       # collisions of each particle: dates pair events
    lastp = np.full(n, E.NONE, dtype=np.int64)  # each particle's last collision partner
    tlast = np.full(n, -math.inf)             # and its time (TC model, collapse guard)
    streak = np.zeros(n, dtype=np.int64)
    gx, gy = (float(g) for g in scene.gravity)
    cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c = E.start(P, t0, size, gx, gy, wall_pos, has_wall,
                                                                   count, lastp, fstat)
    loop = np.array([0.0, t0])
    return (P, cx, cy, head, nxt, prv, int(mask), int(shift), ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop)


def _pack(eng, t, size, gravity, walls):
    """The EDState of the engine's arguments ``eng`` (``_fresh``) after a run to t (copies)."""
    P, cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop = eng
    return EDState(
        t=np.float64(t), x=P[:, E.X:E.Y + 1].copy(), v=P[:, E.VX:E.VY + 1].copy(), t_local=P[:, E.T].copy(),
        omega=P[:, E.W].copy(), radius=P[:, E.R].copy(), cell=np.stack([cx, cy], axis=1),
        head=head.copy(), next=nxt.copy(), prev=prv.copy(), event_t=ev_t.copy(), event_code=ev_p.copy(),
        event_count=ev_c.copy(), count=count.copy(), last_partner=lastp.copy(), last_time=tlast.copy(),
        streak=streak.copy(), loop=loop.copy(), n=int(P.shape[0]), cell_size=float(size), mask=int(mask),
        shift=int(shift), gravity=tuple(float(g) for g in gravity),
        walls=tuple(None if getattr(walls, w) is None else float(getattr(walls, w)) for w in WALL_NAMES))


def _unpack(ck, scene):
    """The engine's arguments (as ``_fresh``) continuing from EDState ``ck``, as fresh arrays."""
    n = ck.n
    P = np.empty((n, 8))
    P[:, E.X:E.Y + 1] = ck.x
    P[:, E.VX:E.VY + 1] = ck.v
    P[:, E.T] = ck.t_local
    P[:, E.R] = ck.radius
    P[:, E.W] = ck.omega
    P[:, E.M] = np.asarray(scene.mass, dtype=float)   # masses may change: predictions do not use them
    i64 = (lambda a: np.array(a, dtype=np.int64))
    cell = i64(ck.cell)
    return (P, cell[:, 0].copy(), cell[:, 1].copy(), i64(ck.head), i64(ck.next), i64(ck.prev), int(ck.mask),
            int(ck.shift), np.array(ck.event_t, dtype=float), i64(ck.event_code), i64(ck.event_count),
            i64(ck.count), i64(ck.last_partner), np.array(ck.last_time, dtype=float), i64(ck.streak),
            np.array(ck.loop, dtype=float))


def _check_checkpoint(ck, scene, state, size):
    """ValueError unless EDState ``ck`` is the engine's state of ``state`` in ``scene``."""
    n = np.shape(scene.radius)[0]
    fix = "pass the final state that jaxgran.ed.simulate returned, unchanged, or contacts=None to start afresh"
    if ck.n != n:
        raise ValueError(f"State.contacts is an EDState of N = {ck.n} particles, the scene has N = {n}; {fix}")
    shapes = dict(x=(n, 2), v=(n, 2), t_local=(n,), omega=(n,), radius=(n,), cell=(n, 2), next=(n,),
                  prev=(n,), event_t=(n + 1,), event_code=(n,), event_count=(n,), count=(n,),
                  last_partner=(n,), last_time=(n,), streak=(n,), loop=(2,), t=(),
                  head=(ck.mask + 1,))
    for name, shape in shapes.items():
        if np.shape(getattr(ck, name)) != shape:
            raise ValueError(f"EDState.{name} must have shape {shape}, got {np.shape(getattr(ck, name))}")
    if float(ck.t) != float(state.t):
        raise ValueError(f"State.contacts is an EDState at t = {float(ck.t)!r} s, the state is at "
                         f"t = {float(state.t)!r} s; {fix}")
    if not np.array_equal(np.asarray(ck.radius), np.asarray(scene.radius, dtype=float)) or ck.cell_size != size:
        raise ValueError(f"Scene.radius differs from the radii of the EDState's predictions; {fix}")
    gravity = tuple(float(g) for g in scene.gravity)
    walls = tuple(None if getattr(scene.walls, w) is None else float(getattr(scene.walls, w)) for w in WALL_NAMES)
    if ck.gravity != gravity or ck.walls != walls:
        raise ValueError(f"the EDState was predicted with gravity {ck.gravity} and walls {ck.walls}, the scene "
                         f"has gravity {gravity} and walls {walls}; {fix}")
    x, v = _flown(np.asarray(ck.x, float), np.asarray(ck.v, float), np.asarray(ck.t_local, float), float(ck.t),
                  *gravity)
    for name, want, got in (("x", x, state.x), ("v", v, state.v), ("omega", np.asarray(ck.omega), state.omega)):
        if not np.array_equal(np.asarray(got, dtype=float), want):
            raise ValueError(f"State.{name} differs from the EDState's particles at t = {float(ck.t)!r} s "
                             f"(it belongs to another state); {fix}")


def _particles(scene, state, t0):
    """The engine's particle rows (x, y, vx, vy, t, r, omega, m), all at t0."""
    P = np.empty((np.shape(scene.radius)[0], 8))
    P[:, E.X:E.Y + 1] = np.asarray(state.x, dtype=float)
    P[:, E.VX:E.VY + 1] = np.asarray(state.v, dtype=float)
    P[:, E.T] = t0
    P[:, E.R] = np.asarray(scene.radius, dtype=float)
    P[:, E.W] = np.asarray(state.omega, dtype=float)
    P[:, E.M] = np.asarray(scene.mass, dtype=float)
    return P


def _partner(code):
    return f"particle {code}" if code >= 0 else f"the {WALL_NAMES[-1 - code]} wall"


def _raise_on_failure(status, i, code, t, tc, min_dt, max_events, t_end):
    if status == E.COLLAPSE:
        hint = ("switch on the TC model (tc > 0, e.g. 1e-5 s)" if tc == 0 else
                "with eps = 0 a particle comes to rest on a wall, a resting contact that instantaneous "
                "collisions cannot hold")
        raise InelasticCollapseError(
            f"inelastic collapse at t = {t!r} s: particle {i} had {MAX_STREAK} consecutive collisions "
            f"less than min_dt = {min_dt!r} s apart, the last with {_partner(code)}; {hint}")
    if status == E.STALLED:
        raise InelasticCollapseError(
            f"the event loop stopped advancing at t = {t!r} s (particle {i}, next event with "
            f"{_partner(code) if code >= -4 else 'a cell boundary'}); a resting contact "
            f"(eps = 0 on a floor?) cannot be represented by instantaneous collisions")
    if status == E.EVENT_LIMIT:
        raise EventLimitError(f"more than max_events = {max_events} events before t_end = {t_end!r} s "
                              f"(reached t = {t!r} s)")

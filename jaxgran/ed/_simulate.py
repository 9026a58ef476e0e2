"""``simulate``: argument checks, output grid, and the call into the event loop."""

from __future__ import annotations

import math
import time

import numpy as np

from .. import _progress, _run
from .._types import Params, Scene, State
from .._validate import check_t_end, prepare
from .._walls import WALL_NAMES
from . import _engine as E
from ._state import EDState

__all__ = ["simulate", "InelasticCollapseError", "EventLimitError", "RECORDS"]

RECORDS = _run.RECORDABLE   # jaxgran.simulate's names (jaxgran.RECORDABLE) and "contacts"
CONTACT_LOG_ROWS = 1024  # initial rows of the collision log (record "contacts"); it doubles when full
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
    Resting contacts (docs/ed-resting.md): a wall collision that gravity
             presses on and that the TC model left dissipative, whose
             outgoing normal speed u would give a flight 2 u / |g_n| shorter
             than tc (or u = 0, for any tc: a sphere placed on the floor at
             rest, eps_wall = 0), leaves the sphere resting on the wall: it
             rolls, or slides with Coulomb friction mu_wall until it rolls
             (beta0_wall = -1 or mu_wall = 0: it slides freely), until a
             collision lifts it or pushes it into the wall.  A collision with
             a resting sphere keeps it there only if its normal speed is 0 or,
             in a collision the TC model left dissipative, below |g_n| tc / 2.
             So a pile whose bottom spheres are kept rattling by TC-elastic
             collisions (every few tc) does not rest on the floor: it goes on
             with TC micro-collisions, as without resting contacts.
    record:  names among "states", "impacts", "impulse", "wall_impulse", "contacts"
             (``RECORDS``, the same as ``jaxgran.RECORDABLE``).
    every:   output and bin interval, s; (t_end - t) / every must be a whole
             number (``jaxgran._run.time_grid``).  None: one interval, the whole
             run (states at t and t_end), as in ``jaxgran.simulate``.
    max_events: raise ``EventLimitError`` beyond this many events (None: no cap).
    progress: a progress bar of simulated time with the ETA (``tqdm.auto``,
             ``jaxgran._progress``); True: from the start, None: once the run
             has taken 2 s, False: none.  Unless False, the event loop runs in
             calls of whole output intervals of about a second of wall time
             each; the engine continues its event sequence exactly from one
             call to the next, so the run is bit-identical with a bar or
             without.  The bar moves at output times only: a run with
             ``every=None`` (one interval) fills it at the end.
    min_dt:  s; a particle with 100 consecutive collisions each less than
             ``min_dt`` after its previous one is in inelastic collapse:
             ``InelasticCollapseError`` (a RuntimeError) names it, its last
             partner and the fix.  So is a loop that stops advancing time.

    Checkpoint and resume: ``final_state.contacts`` is a ``jaxgran.ed.EDState``, the
    engine's own state (each particle at the time of its last event, the cell
    list, the queued events, the collision counts and times the TC model and
    the collapse guard read).  Given a State whose ``contacts`` is an EDState,
    ``simulate`` continues that event sequence instead of predicting afresh,
    so a run 0 -> T1 -> T2 and a run 0 -> T2 give bit-identical final states,
    and, with T1 a multiple k1 of ``every``, bit-identical records over
    [T1, T2): output times are counted in intervals, (k1 + k) every, in both.
    The EDState must belong to the state: the same N, t and radii, the same
    gravity and walls, and x, v, omega equal to its particles flown to t,
    else ValueError; params, tc, masses and the records may change (a sphere
    sliding at the checkpoint keeps its friction until its next event).  Any other
    ``contacts`` (a CD contact cache) is ignored: a fresh start.

    Returns ``(final_state, records)``: a ``State`` of float64 NumPy arrays at
    ``t_end`` (contacts the EDState) and a dict with, as requested,
      t (K+1,), x (K+1, N, 2), v (K+1, N, 2), omega (K+1, N): states at t;
      t_bins (K+1,): bin edges; bin k is [t_bins[k], t_bins[k+1]);
      impacts (K, N) int: collisions per particle (pair and wall) per bin;
      impulse (K, N): per-particle sum of |dP_n| per bin over collisions, kg m/s;
      wall_impulse (K, 4, 2): impulse exerted by the particles on the walls
          left, right, bottom, top (zero where absent) per bin, kg m/s,
          collisions and resting contacts (weight and friction) alike;
      contacts: the collisions of each bin, summed per pair and per
          particle-wall contact (``contacts_from_log``): contact_frame (M,)
          int32, the frame k = bin + 1 that ends the bin; contact_i (M,) int32;
          contact_j (M,) int32, the partner (i < j) or a wall, -1 left, -2
          right, -3 bottom, -4 top; contact_n (M, 2), the unit normal from j
          into i; contact_pn, contact_pt (M,) the normal and tangential
          (t = (-n_y, n_x)) impulse on i over the bin, kg m/s.  Collisions
          only: a sphere resting on a wall (above) has no rows for the weight
          and friction it puts on the wall between collisions, nor for the
          normal momentum its landing removes, so where spheres rest on a
          wall its rows do not add up to its wall_impulse;
    and always ``info``, the run's statistics, as for ``jaxgran.simulate``:
    max_overlap (m, largest overlap seen at any event or output time) and
    wall_time_s, then n_collisions (pairs), n_wall_collisions,
    n_cell_crossings, n_stale_events, n_tc_collisions (made elastic by the TC
    model), n_tc_smooth_collisions (of those, also smooth), n_landings (wall
    collisions that ended in a resting contact), n_roll_events (slides that
    ended in rolling), n_resting (spheres resting at t_end), n_events,
    events_per_second, collisions_per_second (pair + wall).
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
    record = _run.normalise_record(record)
    want = {name: name in record for name in RECORDS}

    t0, t_end = float(state.t), float(t_end)
    t_out = _run.time_grid(t0, t_end, every).edges()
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
    P, rest = eng[0], eng[1]

    # unrequested records get dummy arrays that the loop never touches
    out_x = np.zeros((K + 1, n, 2) if want["states"] else (1, 1, 2))
    out_v = np.zeros_like(out_x)
    out_w = np.zeros(out_x.shape[:2])
    impacts = np.zeros((K, n) if want["impacts"] else (1, 1), dtype=np.int64)
    impulse = np.zeros((K, n) if want["impulse"] else (1, 1))
    wall_imp = np.zeros((K, 4, 2) if want["wall_impulse"] else (1, 4, 2))
    clog_i = np.zeros((CONTACT_LOG_ROWS if want["contacts"] else 0, 3), dtype=np.int64)  # collision log
    clog_f = np.zeros((clog_i.shape[0], 4))
    n_log = 0
    istat = np.zeros(E.N_ISTAT, dtype=np.int64)
    fail = np.zeros(2, dtype=np.int64)
    limit = np.iinfo(np.int64).max if max_events is None else int(max_events)

    # the engine continues its event sequence exactly from one call to the next, and stops a call
    # only at an output time: a run cut into calls at output times (for the bar) is the same run
    chunked = progress is not False and K > 1
    pacer = _progress.Pacer(1 if chunked else max(K, 1), compiles=False, fixed=not chunked)
    # counted in output intervals, shown in simulated ms
    bar = _progress.bar(K, progress, desc="jaxgran.ed.simulate", unit="ms",
                        unit_scale=(t_out[-1] - t_out[0]) * 1e3 / K if K else False)
    start = time.perf_counter()
    j0 = 0
    try:
        while True:
            j1 = min(K, j0 + pacer.size)
            cut = (lambda a, on, extra=1: a[j0:j1 + extra] if on else a)
            # the log (regrown by the engine) and its row count carry over; rows log the global bin j0 + b
            pacer.start()
            status, clog_i, clog_f, n_log = E.run(
                *eng, gx, gy, wall_pos, has_wall, float(scene.q), law, tc, tc_smooth,
                float(min_dt), MAX_STREAK, t_out[j0:j1 + 1], size, want["states"], want["impacts"],
                want["impulse"], want["wall_impulse"], cut(out_x, want["states"]),
                cut(out_v, want["states"]), cut(out_w, want["states"]), cut(impacts, want["impacts"], 0),
                cut(impulse, want["impulse"], 0), cut(wall_imp, want["wall_impulse"], 0), limit,
                istat, fstat, fail, want["contacts"], clog_i, clog_f, n_log, j0)
            pacer.done(j1 - j0, K - j1)
            if status != E.OK:
                break
            bar.update(j1 - j0)
            j0 = j1
            if j0 >= K:
                break
    finally:
        bar.close()
    wall_time = time.perf_counter() - start
    _raise_on_failure(status, int(fail[0]), int(fail[1]), float(fstat[E.T_FAIL]), tc, min_dt, max_events, t_end)

    x, v, omega = _flown(P, t_end)
    final = State(x=x, v=v, omega=omega, t=np.float64(t_end),
                  contacts=_pack(eng, t_end, size, (gx, gy), walls))

    states = None
    if want["states"]:
        out_x[0], out_v[0], out_w[0] = state.x, state.v, state.omega
        states = (out_x, out_v, out_w)
    bins = {"impacts": impacts, "impulse": impulse, "wall_impulse": wall_imp}
    contacts = contacts_from_log(clog_i[:n_log], clog_f[:n_log]) if want["contacts"] else None
    n_coll = int(istat[E.N_PAIR] + istat[E.N_WALL])
    rate = (lambda c: c / wall_time) if wall_time > 0 else (lambda c: math.nan)
    info = dict(
        max_overlap=float(fstat[E.MAX_OVERLAP]), wall_time_s=wall_time,
        n_collisions=int(istat[E.N_PAIR]), n_wall_collisions=int(istat[E.N_WALL]),
        n_cell_crossings=int(istat[E.N_CROSS]), n_stale_events=int(istat[E.N_STALE]),
        n_tc_collisions=int(istat[E.N_TC]), n_tc_smooth_collisions=int(istat[E.N_SMOOTH]),
        n_landings=int(istat[E.N_LAND]), n_roll_events=int(istat[E.N_ROLL]), n_resting=int(np.sum(rest != E.FREE)),
        n_events=int(istat[E.N_EVENTS]), events_per_second=rate(int(istat[E.N_EVENTS])),
        collisions_per_second=rate(n_coll))
    rec = _run.assemble(record, t_out, info, states=states, bins={k: bins[k] for k in record if k in bins},
                         contacts=contacts)
    return final, rec


def contacts_from_log(log_i, log_f) -> dict:
    """The ``"contacts"`` record from a collision log: rows of ``log_i``
    (bin, i, partner) and ``log_f`` (n_x, n_y, P_n, P_t), see ``E.run``.

    A pair is stored once with i < j (swapping the two flips the normal and
    keeps P_n, P_t).  The collisions of one contact in one bin are summed as
    impulse vectors P = sum(P_n n + P_t t); the stored normal is the P_n-weighted
    mean normal (normalised), and P_n, P_t are P's components along it, so that
    P = pn n + pt t holds exactly for every row.  Rows are sorted by frame, i, j.
    """
    b = log_i[:, 0].astype(np.int64)
    i, j = log_i[:, 1].astype(np.int64), log_i[:, 2].astype(np.int64)
    n, pn, pt = log_f[:, 0:2].copy(), log_f[:, 2], log_f[:, 3]
    swap = (j >= 0) & (j < i)
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    n[swap] *= -1.0
    tang = np.stack([-n[:, 1], n[:, 0]], axis=1)
    vec = pn[:, None] * n + pt[:, None] * tang
    # one int64 key per (bin, i, j), j shifted past the wall codes: a 1-D unique is fast
    span = int(max(i.max(initial=0), j.max(initial=0))) + 5
    if (int(b.max(initial=0)) + 1) * span * span < 2**62:
        uniq, inv = np.unique((b * span + i) * span + (j + 4), return_inverse=True)
        cols = np.stack([uniq // (span * span), (uniq // span) % span, uniq % span - 4], axis=1)
    else:  # pragma: no cover - keys beyond int64: the slower row-wise unique
        cols, inv = np.unique(np.stack([b, i, j], axis=1), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    m = cols.shape[0]
    sums = lambda w: np.bincount(inv, weights=w, minlength=m)
    p_sum = np.stack([sums(vec[:, 0]), sums(vec[:, 1])], axis=1)
    n_sum = np.stack([sums(pn * n[:, 0]), sums(pn * n[:, 1])], axis=1)
    norm = np.linalg.norm(n_sum, axis=1, keepdims=True)
    n_hat = np.divide(n_sum, norm, out=np.zeros_like(n_sum), where=norm > 0)
    t_hat = np.stack([-n_hat[:, 1], n_hat[:, 0]], axis=1)
    return {"contact_frame": (cols[:, 0] + 1).astype(np.int32), "contact_i": cols[:, 1].astype(np.int32),
            "contact_j": cols[:, 2].astype(np.int32), "contact_n": n_hat,
            "contact_pn": np.sum(p_sum * n_hat, axis=1), "contact_pt": np.sum(p_sum * t_hat, axis=1)}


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


def _flown(P, t):
    """Positions, velocities (N, 2) and spins (N,) of particle rows P flown from their own times to t."""
    s = t - P[:, E.T]
    a = P[:, E.AX:E.AY + 1]
    x, v = P[:, E.X:E.Y + 1], P[:, E.VX:E.VY + 1]
    return x + (v + 0.5 * a * s[:, None]) * s[:, None], v + a * s[:, None], P[:, E.W] + P[:, E.AW] * s


def _fresh(scene, state, t0, size, wall_pos, has_wall, fstat):
    """The engine's arguments for a run that starts at t0: every event predicted afresh."""
    P = _particles(scene, state, t0)
    n = P.shape[0]
    rest = np.full(n, E.FREE, dtype=np.int64)  # resting contacts: none yet (a wall event at s = 0 makes them)
    count = np.zeros(n, dtype=np.int64)       # collisions of each particle: dates pair events
    lastp = np.full(n, E.NONE, dtype=np.int64)  # each particle's last collision partner
    tlast = np.full(n, -math.inf)             # and its time (TC model, collapse guard)
    streak = np.zeros(n, dtype=np.int64)
    cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c = E.start(P, rest, t0, size, wall_pos, has_wall,
                                                                   count, lastp, fstat)
    loop = np.array([0.0, t0])
    return (P, rest, cx, cy, head, nxt, prv, int(mask), int(shift), ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop)


def _pack(eng, t, size, gravity, walls):
    """The EDState of the engine's arguments ``eng`` (``_fresh``) after a run to t (copies)."""
    P, rest, cx, cy, head, nxt, prv, mask, shift, ev_t, ev_p, ev_c, count, lastp, tlast, streak, loop = eng
    return EDState(
        t=np.float64(t), x=P[:, E.X:E.Y + 1].copy(), v=P[:, E.VX:E.VY + 1].copy(), t_local=P[:, E.T].copy(),
        omega=P[:, E.W].copy(), accel=P[:, list(E.ACCEL)].copy(), rest=rest.copy(), radius=P[:, E.R].copy(),
        cell=np.stack([cx, cy], axis=1),
        head=head.copy(), next=nxt.copy(), prev=prv.copy(), event_t=ev_t.copy(), event_code=ev_p.copy(),
        event_count=ev_c.copy(), count=count.copy(), last_partner=lastp.copy(), last_time=tlast.copy(),
        streak=streak.copy(), loop=loop.copy(), n=int(P.shape[0]), cell_size=float(size), mask=int(mask),
        shift=int(shift), gravity=tuple(float(g) for g in gravity),
        walls=tuple(None if getattr(walls, w) is None else float(getattr(walls, w)) for w in WALL_NAMES))


def _unpack(ck, scene):
    """The engine's arguments (as ``_fresh``) continuing from EDState ``ck``, as fresh arrays."""
    n = ck.n
    P = np.empty((n, E.NCOL))
    P[:, E.X:E.Y + 1] = ck.x
    P[:, E.VX:E.VY + 1] = ck.v
    P[:, E.T] = ck.t_local
    P[:, E.R] = ck.radius
    P[:, E.W] = ck.omega
    P[:, list(E.ACCEL)] = ck.accel
    P[:, E.M] = np.asarray(scene.mass, dtype=float)   # masses may change: predictions do not use them
    i64 = (lambda a: np.array(a, dtype=np.int64))
    cell = i64(ck.cell)
    return (P, i64(ck.rest), cell[:, 0].copy(), cell[:, 1].copy(), i64(ck.head), i64(ck.next), i64(ck.prev),
            int(ck.mask),
            int(ck.shift), np.array(ck.event_t, dtype=float), i64(ck.event_code), i64(ck.event_count),
            i64(ck.count), i64(ck.last_partner), np.array(ck.last_time, dtype=float), i64(ck.streak),
            np.array(ck.loop, dtype=float))


def _check_checkpoint(ck, scene, state, size):
    """ValueError unless EDState ``ck`` is the engine's state of ``state`` in ``scene``."""
    n = np.shape(scene.radius)[0]
    fix = "pass the final state that jaxgran.ed.simulate returned, unchanged, or contacts=None to start afresh"
    if ck.n != n:
        raise ValueError(f"State.contacts is an EDState of N = {ck.n} particles, the scene has N = {n}; {fix}")
    shapes = dict(x=(n, 2), v=(n, 2), t_local=(n,), omega=(n,), accel=(n, 3), rest=(n,), radius=(n,), cell=(n, 2),
                  next=(n,),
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
    x, v, omega = _flown(_unpack(ck, scene)[0], float(ck.t))
    for name, want, got in (("x", x, state.x), ("v", v, state.v), ("omega", omega, state.omega)):
        if not np.array_equal(np.asarray(got, dtype=float), want):
            raise ValueError(f"State.{name} differs from the EDState's particles at t = {float(ck.t)!r} s "
                             f"(it belongs to another state); {fix}")


def _particles(scene, state, t0):
    """The engine's particle rows (x, y, vx, vy, t, r, ax, ay, omega, m, alpha), all at t0, flying."""
    P = np.empty((np.shape(scene.radius)[0], E.NCOL))
    P[:, E.X:E.Y + 1] = np.asarray(state.x, dtype=float)
    P[:, E.VX:E.VY + 1] = np.asarray(state.v, dtype=float)
    P[:, E.T] = t0
    P[:, E.R] = np.asarray(scene.radius, dtype=float)
    P[:, E.W] = np.asarray(state.omega, dtype=float)
    P[:, E.M] = np.asarray(scene.mass, dtype=float)
    P[:, E.AX:E.AY + 1] = np.asarray(scene.gravity, dtype=float)
    P[:, E.AW] = 0.0
    return P


def _partner(code):
    return f"particle {code}" if code >= 0 else f"the {WALL_NAMES[-1 - code]} wall"


def _raise_on_failure(status, i, code, t, tc, min_dt, max_events, t_end):
    if tc == 0:
        fix = ("switch on the TC model (tc > 0, e.g. the default 1e-5 s): it makes collisions that follow a "
               "partner's previous one within tc elastic, and lets particles rest on walls")
    else:
        fix = (f"the TC model with tc = {tc!r} s did not stop it: a larger tc (or tc_smooth = tc, which makes "
               "every collision within tc dissipation-free) makes more of these collisions elastic")
    if status == E.COLLAPSE:
        raise InelasticCollapseError(
            f"inelastic collapse at t = {t!r} s: particle {i} had {MAX_STREAK} consecutive collisions each "
            f"less than min_dt = {min_dt!r} s after the previous one (a rate above {1 / min_dt:.3g} per "
            f"second), the last with {_partner(code)}; infinitely many collisions in finite time, which "
            f"an event-driven engine cannot pass; {fix}")
    if status == E.STALLED:
        raise InelasticCollapseError(
            f"the event loop stopped advancing at t = {t!r} s: more than a million events at that same "
            f"time, the last of particle {i} with "
            f"{_partner(code) if code >= -4 else 'a cell boundary'} (a contact that keeps closing at zero "
            f"approach speed, e.g. a sphere placed exactly on a resting one); {fix}")
    if status == E.EVENT_LIMIT:
        raise EventLimitError(f"more than max_events = {max_events} events before t_end = {t_end!r} s "
                              f"(reached t = {t!r} s)")

"""What accuracy costs in time: a grid over the CD solver's knobs, each point with its
wall time and its errors against references, written as a CSV and a chart.

    rows = jaxgran.accuracy.run("out", quick=True, preset="b")     # or: jaxgran accuracy --out out --quick

The grid varies one knob at a time around a base point (``BASE``): the step ``dt``,
the Gauss-Seidel ``sweeps``, the early-exit ``tol`` (m/s; the sweeps are then a cap)
and ``accelerate`` (sweep counts with acceleration on).  Each point runs

- the closed forms (``CASES``): an oblique binary collision against
  ``jaxgran.collision``; a bouncing ball's apex ratio against eps^2; a sliding,
  spinning sphere's rolling velocity (v0 + q R w0) / (1 + q); a sphere rolling
  down an incline at g sin(a) / (1 + q); a static column's floor force against
  its weight (frictionless side walls, so the floor carries all of it); an
  elastic frictionless pile of 200 in a closed box keeping its energy (error
  |E(T) - E(0)| / E_kin(0)); the bouncing ball's d(height at 60 ms)/d(drop height)
  through ``jax.grad`` of ``rollout`` (NaN where reverse mode cannot pass tol > 0: the
  vectorised sweeps' early exit, ``Solver(kernel="xla")``).  Error: relative, dimensionless.
- the paper's falling pile (``scenes.falling_pile(preset)``, relaxed piles of
  several seeds, bottom removed at t = 0) against the event-driven engine on the
  same piles, through ``jaxgran.paper.compare`` (the distances ``jaxgran
  crosscheck`` reports): the centre of mass's fall z(t) - z(0) (largest
  difference over the run), K(z, t), pp(z, t), the side-wall
  impulse and the time of the dynamic arch (the first crack,
  ``observables.first_crack``; the run's end when none opens).  Each error is the
  mean over seeds of the CD-ED distance divided by the mean ED-ED distance between
  seeds: below 1, CD is as close to ED as another seed of ED is.  ``score`` is the
  largest of the five.
- ED against itself (``null_errors``): ED rerun on every pile from velocities perturbed
  at the noise floor (``NULL_DV``), scored as a CD point is.  Its scores are what a
  solver indistinguishable from ED scores; ``threshold`` makes the rule "within ED's
  spread" of them (rows with ``knob`` "ed-null", cases "null:...").

Wall times are of warm runs: the compile is timed apart (``compile_s``).  Rows with
``knob`` "ed" hold the ED engine's own time on the pile.
"""

from __future__ import annotations

import csv
import json
import itertools
import math
import os
import time
import warnings

import jax.numpy as jnp
import numpy as np

from . import io, scenes
from . import observables as ob
from ._accuracy import AccuracyWarning
from ._types import Params, Scene, Solver, State, Walls

__all__ = ["run", "grid", "points", "pareto_front", "pick", "threshold", "null_errors", "NULL_DV", "NULL_REPS",
           "CASES", "PILE_ERRORS", "BASE", "KNOBS",
           "QUICK_KNOBS", "QUICK_BASE", "column", "case_error", "pile_errors", "write_table", "presets_table", "COLUMNS",
           "LMGC90_SECONDS", "read_csv", "chart", "peers", "splice"]

BASE = dict(dt=2e-5, sweeps=20, tol=0.0, accelerate=False)
"""The point the full grid varies one knob at a time around."""
KNOBS = {"dt": (1e-4, 5e-5, 2e-5, 1e-5, 5e-6), "sweeps": (5, 10, 20, 50, 100),
         "tol": (0.0, 1e-6, 1e-5, 1e-4, 1e-3), "accelerate": (5, 10, 20, 50, 100)}
"""The full grid's values per knob (tol in m/s, with ``sweeps`` the cap).  ``accelerate``'s
values are sweep counts with acceleration on, so that its curve lies beside the plain
``sweeps`` curve; ``True``/``False`` set it on or off at the base's sweeps."""
QUICK_BASE = dict(dt=5e-5, sweeps=20, tol=0.0, accelerate=False)
QUICK_KNOBS = {"dt": (1e-4, 5e-5), "sweeps": (10, 20)}
"""Quick mode: two values of dt and of sweeps (three distinct programs per case: each
compiles for seconds); tol and accelerate only in the full grid."""

PILE_RECORD = ("states", "impulse", "wall_impulse")
"""What the CD pile runs record: what the five errors need (impacts are not: a smaller program)."""
PILE_ERRORS = ("com", "kinetic", "pressure", "wall_impulse", "arch")
COLUMNS = ("knob", "dt", "sweeps", "tol", "accelerate", "case", "error", "wall_s", "compile_s",
           "mean_sweeps", "max_overlap_d", "rep")
"""``rep``: the repetition of an "ed-null" row (0 in every other row)."""

REFERENCE_TC = 1e-8
"""The ED reference's TC model duration, s.  The TC model (``ed.simulate``'s ``tc``) is a
regularisation with an effect of its own: on the full 1562-sphere piles (seeds 0-2, 0.1 s)
the centre of mass's fall moves from -39.4 mm at ED's default tc = 1e-5 s to -36.3 mm at
1e-8 s in preset (a), and from -46.8 to -42.3 mm in preset (b), while ED's seed-to-seed
spread at tc = 1e-5 s is 0.05 mm in (a).  At 1e-8 s the fall agrees with 1e-7 s and 3e-8 s
within the seed spread, and with converged CD (dt 1e-5 s: -36.2 mm in (a), seed 0); so the
chart measures CD against ED converged in tc, not against ED's regularisation
(docs/accuracy.md).  ``paper.crosscheck`` and ``crackmap`` take it too."""

NULL_DV = 1e-6
"""m/s: the rms (per component) of the random velocities added to each pile at release for ED's
runs against itself (``null_errors``).  A sphere moves 1e-4 d with it in 0.1 s, far below anything
the errors resolve; ED's own chaos has saturated at it by 0.1 s in both presets (full piles, seeds
0-2, 3 repetitions each: 1e-7 and 1e-6 m/s give scores 0.94-2.4 in (b), 1e-9 m/s only 0.5-0.7,
the runs still partly correlated; in (a) 1e-9 to 1e-6 m/s all give 1.0-2.1; docs/accuracy.md)."""
NULL_REPS = 8
"""Repetitions of ED against itself in the full run (each reruns every seed's pile)."""

LMGC90_SECONDS = {1e-4: 30.0, 2e-5: 123.0}
"""LMGC90 on the paper's 0.1 s fall on the development machine (dt 2e-5: 116-130 s), quoted, not run."""

G = 9.81
R, D = 5e-4, 1e-3
MASS = 2500.0 * 4 / 3 * math.pi * R ** 3     # glass sphere, kg


# ------------------------------------------------------------------ the grid


def points(knobs: dict, base: dict) -> list:
    """[(knob, solver settings)]: each knob's values with the others at ``base``."""
    bad = set(knobs) - set(BASE)
    if bad:
        raise ValueError(f"unknown knob(s) {sorted(bad)}; the knobs are {sorted(BASE)}")
    out = []
    for knob, values in knobs.items():
        for v in values:
            if knob == "accelerate" and not isinstance(v, bool):
                out.append((knob, {**base, "accelerate": True, "sweeps": int(v)}))
            else:
                out.append((knob, {**base, knob: v}))
    return out


def grid(quick: bool = False) -> list:
    """The default grid of ``run``: ``points(QUICK_KNOBS, QUICK_BASE)`` or ``points(KNOBS, BASE)``."""
    return points(QUICK_KNOBS, QUICK_BASE) if quick else points(KNOBS, BASE)


def _solver(s):
    return Solver(dt=float(s["dt"]), sweeps=int(s["sweeps"]), tol=float(s["tol"]), accelerate=bool(s["accelerate"]))


def _key(s):
    return (float(s["dt"]), int(s["sweeps"]), float(s["tol"]), bool(s["accelerate"]))


# ------------------------------------------------------------------ closed forms


def column(width: int, rows: int):
    """(scene, state): a hexagonal column at rest, ``rows`` rows alternating ``width`` and
    ``width - 1`` touching glass spheres (d = 1 mm), between walls x = 0 and x = width d,
    on a floor at y = 0."""
    n = rows // 2 * (2 * width - 1) + rows % 2 * width
    x = scenes.hex_lattice(n, width * D, D, delta=0.0, rows_of=(width, width - 1))
    scene = Scene(radius=jnp.full((n,), R), mass=jnp.full((n,), MASS),
                  walls=Walls(left=0.0, right=width * D, bottom=0.0), gravity=(0.0, -G))
    return scene, State(x=jnp.asarray(x), v=jnp.zeros((n, 2)), omega=jnp.zeros(n), t=0.0)


def _ball_on_floor(x, v, omega, gravity=(0.0, -G)):
    scene = Scene(radius=jnp.asarray(np.full(1, R)), mass=jnp.asarray(np.full(1, MASS)), walls=Walls(bottom=0.0),
                  gravity=gravity)
    return scene, State(x=jnp.asarray(np.array([x], float)), v=jnp.asarray(np.array([v], float)),
                        omega=jnp.asarray(np.array([omega], float)), t=0.0)


def _collision():
    # an oblique, spinning pair in free space; contact after about 13 us
    scene = Scene(radius=jnp.asarray(np.array([R, 0.7 * R])), mass=jnp.asarray(np.array([MASS, 2 * MASS])),
                  gravity=(0.0, 0.0))
    x = np.array([[0.0, 0.0], [1.7 * R + 1e-5, 3e-4]])
    v = np.array([[0.5, 0.1], [-0.3, 0.0]])
    w = np.array([100.0, -50.0])
    state = State(x=jnp.asarray(x), v=jnp.asarray(v), omega=jnp.asarray(w), t=0.0)
    params = Params(eps=0.9, mu=0.5, beta0=0.2)

    def error(final, rec):
        from ._law import collision
        d0, u, reach = x[0] - x[1], v[0] - v[1], 1.7 * R
        a, b, c = u @ u, 2 * d0 @ u, d0 @ d0 - reach ** 2
        tc = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
        n = (d0 + u * tc) / reach
        ref = collision(n, v[0], w[0], v[1], w[1], R, 0.7 * R, MASS, 2 * MASS, 0.9, 0.5, 0.2)
        want = np.concatenate([np.asarray(ref[0]), [float(ref[1]) * R], np.asarray(ref[2]), [float(ref[3]) * 0.7 * R]])
        got = np.concatenate([np.asarray(final.v[0], float), [float(final.omega[0]) * R],
                              np.asarray(final.v[1], float), [float(final.omega[1]) * 0.7 * R]])
        return float(np.max(np.abs(got - want)) / np.max(np.abs(want)))
    return scene, params, state, 2e-4, None, ("states",), error


def _ball():
    # h0 = 10 d: first impact at 45 ms, second at 117 ms; the apex after the first bounce
    # from the state at 60 ms, in free flight
    eps, h0 = 0.8, 10 * D
    scene, params, state = scenes.bouncing_ball(h0, eps=eps, r=R)

    def error(final, rec):
        y, vy = float(final.x[0, 1]) - R, float(final.v[0, 1])
        return abs((y + vy ** 2 / (2 * G)) / h0 / eps ** 2 - 1)
    return scene, params, state, 0.06, None, ("states",), error


def _slide():
    q, v0, wc0 = 0.4, 0.1, 50.0                   # wc0: clockwise spin, rad/s
    scene, state = _ball_on_floor([0.0, R], [v0, 0.0], -wc0)
    v_roll = (v0 + q * R * wc0) / (1 + q)

    def error(final, rec):
        return max(abs(float(final.v[0, 0]) - v_roll), abs(-float(final.omega[0]) * R - v_roll)) / v_roll
    return scene, Params(eps=0.5, mu=0.3, beta0=0.2), state, 0.05, None, ("states",), error


def _incline():
    # gravity tilted by 0.2 rad: rolls without slipping since tan(0.2) < (1 + q) mu / q
    q, slope, t_end = 0.4, 0.2, 0.05
    g = (G * math.sin(slope), -G * math.cos(slope))
    scene, state = _ball_on_floor([0.0, R], [0.0, 0.0], 0.0, gravity=g)
    v_want = g[0] / (1 + q) * t_end

    def error(final, rec):
        return abs(float(final.v[0, 0]) - v_want) / v_want
    return scene, Params(eps=0.5, mu=0.5, beta0=0.2), state, t_end, None, ("states",), error


def _column():
    # frictionless side walls: with wall friction the weight's split between floor and walls
    # is statically indeterminate; the floor force is averaged over the run's second half
    scene, state = column(10, 10)
    t_end = 0.004

    def error(final, rec):
        return abs(float(ob.floor_load(rec, scene)[-1]) - 1.0)
    return scene, Params(eps=0.5, mu=0.5, beta0=0.2, mu_wall=0.0), state, t_end, t_end / 2, ("wall_impulse",), error


def _energy():
    # elastic, frictionless, in a closed box under gravity: energy is conserved
    scene, params, state = scenes.falling_pile("b", n=200, delta=0.01, bottom=True, relaxed=False, eps=1.0,
                                               eps_wall=1.0, mu=0.0, mu_wall=0.0, beta0=-1.0, beta0_wall=-1.0)
    top = float(np.max(np.asarray(state.x)[:, 1])) + 2.5 * D
    scene = scene.replace(walls=scene.walls.replace(top=top))
    e = lambda rec: ob.energies(rec, scene)
    def error(final, rec):
        en = e(rec)
        return abs(float(en["total"][-1] - en["total"][0])) / float(en["kinetic"][0] + en["rotational"][0])
    return scene, params, state, 0.004, None, ("states",), error


def _ball_grad():
    # d(height at 60 ms)/d(drop height) through jax.grad of rollout, against the closed form
    # of one bounce: y = v1 s - g s^2 / 2, s = T - t1, t1 = sqrt(2 h0 / g), v1 = eps g t1
    eps, h0, t_end = 0.8, 10 * D, 0.06
    t1 = math.sqrt(2 * h0 / G)
    want = ((1 + eps) * (t_end - t1) - eps * t1) / t1

    def measure(solver):
        import jax
        import jaxgran
        scene, params, state = scenes.bouncing_ball(h0, eps=eps, r=R)
        state = jaxgran.init_contacts(scene, state, solver)
        n_steps = int(round(t_end / solver.dt))

        def height(h):
            final, _, _ = jaxgran.rollout(scene, params, state.replace(x=state.x.at[0, 1].set(R + h)), solver,
                                          n_steps)
            return final.x[0, 1] - R
        h = jnp.asarray(h0, state.x.dtype)
        t0 = time.perf_counter()
        try:
            exe = jax.jit(jax.grad(height)).lower(h).compile()
        except Exception:      # tol > 0 with kernel "xla": a while_loop, which reverse mode cannot take
            return dict(error=math.nan, wall_s=math.nan, compile_s=math.nan, mean_sweeps=math.nan,
                        max_overlap_d=math.nan)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        got = float(exe(h))
        return dict(error=abs(got - want) / abs(want), wall_s=time.perf_counter() - t0, compile_s=compile_s,
                    mean_sweeps=float(solver.sweeps), max_overlap_d=math.nan)
    return measure


CASES = {"collision": _collision, "ball": _ball, "slide": _slide, "incline": _incline, "column": _column,
         "energy": _energy, "ball_grad": _ball_grad}
"""Closed-form cases: name -> builder of (scene, params, state, t_end, every, record, error(final, records)),
or of a function solver -> the row's dict (``ball_grad``: a gradient, not a ``simulate`` run)."""
QUICK_CASES = ("ball", "slide")


def _simulate(scene, params, state, solver, t_end, **kw):
    import jaxgran
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AccuracyWarning)      # the grid's coarse points are meant to be coarse
        return jaxgran.simulate(scene, params, state, solver, t_end, progress=False, **kw)


def case_error(name: str, solver: Solver) -> dict:
    """One closed-form case at ``solver``: ``{"error", "wall_s", "compile_s", "mean_sweeps",
    "max_overlap_d"}``.  The case runs twice: the second, warm run is timed."""
    if name not in CASES:
        raise ValueError(f"case must be one of {sorted(CASES)}, got {name!r}")
    built = CASES[name]()
    if callable(built):
        return built(solver)
    scene, params, state, t_end, every, record, error = built
    t0 = time.perf_counter()
    _simulate(scene, params, state, solver, t_end, every=every, record=record)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    final, rec = _simulate(scene, params, state, solver, t_end, every=every, record=record)
    wall = time.perf_counter() - t0
    return dict(error=error(final, rec), wall_s=wall, compile_s=max(first - wall, 0.0),
                mean_sweeps=rec["info"]["mean_sweeps"], max_overlap_d=rec["info"]["max_overlap"] / D)


# ------------------------------------------------------------------ the falling pile


def _times(t_end, every):
    """Output times for the profiles: a quarter, half, three quarters of the run and its end."""
    k = int(round(t_end / every))
    return tuple(sorted({max(1, int(round(k * f))) * every for f in (0.25, 0.5, 0.75, 1.0)}))


def _distances(a, b, scene, t_end, every):
    """The five pile distances between two runs of one pile (``paper.compare``)."""
    from .paper import compare
    # pp(z) over 5 ms as in the paper's Fig. 6, less in short runs; whole recording intervals
    window = max(1, int(round(min(5e-3, t_end / 4) / every))) * every
    c = compare(a, b, scene, times=_times(t_end, every), window=window)
    mean = lambda prefix: float(np.nanmean([v for k, v in c.items() if k.startswith(prefix)] or [np.nan]))
    # no crack by the end of the run: the arch time is censored at the run's end
    arch = lambda t: t_end if math.isnan(t) else t
    # the fall of the centre of mass, z(t) - z(0): two seeds' piles start at slightly
    # different heights, which is not the spread chaos gives
    za, zb = (ob.centre_of_mass(r, scene)["z"] for r in (a, b))
    com = float(np.max(np.abs((za - za[0]) - (zb - zb[0]))))
    return dict(com=com, kinetic=mean("kinetic_l1_"), pressure=mean("pressure_l1_"),
                wall_impulse=abs(c["wall_impulse_cd"] - c["wall_impulse_ed"]),
                arch=abs(arch(c["crack_cd_t"]) - arch(c["crack_ed_t"])))


def pile_errors(cd_runs, ed_runs, scene, t_end, every) -> dict:
    """Each pile error (``PILE_ERRORS``) as the mean over seeds of the CD-ED distance over the
    mean ED-ED distance between seeds (all pairs), and ``score``, the largest.  Needs two seeds
    or more.  The arch time's spread is floored at the recording interval ``every``."""
    if len(ed_runs) < 2 or len(cd_runs) != len(ed_runs):
        raise ValueError(f"need one CD run per ED run and two seeds or more, got {len(cd_runs)} CD and "
                         f"{len(ed_runs)} ED runs")
    err = [_distances(c, e, scene, t_end, every) for c, e in zip(cd_runs, ed_runs)]
    spread = [_distances(a, b, scene, t_end, every) for a, b in itertools.combinations(ed_runs, 2)]
    out = {}
    for k in PILE_ERRORS:
        den = float(np.nanmean([s[k] for s in spread]))
        den = max(den, every) if k == "arch" else max(den, 1e-300)
        out[k] = float(np.nanmean([e[k] for e in err])) / den
    out["score"] = float(np.nanmax([out[k] for k in PILE_ERRORS]))
    return out


def null_errors(piles, ed_runs, t_end, every, tc, *, dv=NULL_DV, reps=NULL_REPS, log=print) -> list:
    """ED against itself: ``reps`` reruns of ED (TC model ``tc``) on every pile of ``piles``
    ((scene, params, state) per seed), each from the pile's velocities plus random ones of rms
    ``dv`` m/s per component (repetition k, seed s: ``numpy.random.default_rng((k, s))``), scored
    against ``ed_runs`` by ``pile_errors`` as a CD point is.  A list of ``reps`` dicts.

    The same pile and a perturbation at the noise floor: what separates these runs from
    ``ed_runs`` is ED's own chaos, so their scores are what a solver indistinguishable from ED
    gets.  On the paper's piles they lie well above 0 and often above 1 (docs/accuracy.md)."""
    from . import ed, paper
    if not (isinstance(reps, (int, np.integer)) and reps >= 1):
        raise ValueError(f"reps must be an int >= 1, got {reps!r}")
    if not (math.isfinite(dv) and dv > 0):
        raise ValueError(f"dv must be a finite velocity > 0 m/s, got {dv!r}")
    out = []
    for k in range(int(reps)):
        runs = []
        for s, (scene, params, state) in enumerate(piles):
            v = np.asarray(state.v)
            kick = dv * np.random.default_rng((k, s)).standard_normal(v.shape)
            _, rec = ed.simulate(scene, params, state.replace(v=jnp.asarray(v + kick, v.dtype)), t_end, tc=tc,
                                 record=paper.RECORD, every=every, progress=False)
            runs.append(rec)
        out.append(pile_errors(runs, ed_runs, piles[0][0], t_end, every))
        log(f"ED against itself, repetition {k}: score {out[-1]['score']:.3g}")
    return out


def threshold(rows) -> dict:
    """The rule "within ED's spread" for ``rows``: per pile error (``PILE_ERRORS``), the
    largest value ED gets against itself (the "ed-null" rows), and never below 1, the
    seed-to-seed spread; all 1 when the rows hold no null.  With R repetitions, a solver
    indistinguishable from ED exceeds one error's bound with probability 1/(R + 1)."""
    null = _null(rows)
    return {k: max([1.0] + [e[k] for e in null if np.isfinite(e.get(k, math.nan))]) for k in PILE_ERRORS}


def _pile_setup(preset, n, seeds, t_end, every, tc, log):
    from . import paper
    piles, ed_runs, ed_wall = [], [], []
    for s in seeds:
        r = paper.run(preset, "ed", n=n, seed=s, t_end=t_end, every=every, tc=tc, progress=False)
        piles.append(scenes.falling_pile(preset, n=n, seed=s))
        ed_runs.append(r.records)
        ed_wall.append(r.meta["wall_seconds"])
        log(f"ED seed {s}: {r.meta['wall_seconds']:.2f} s")
    # the first ED run includes numba's loading of its compiled code
    return piles, ed_runs, min(ed_wall)


def _capacities(piles):
    """Contact-buffer capacities for every seed's pile (seed 0's), the fastest
    initial speed (m/s) and the largest radius (m): one cache layout for all seeds, so that
    the seeds share one compiled program."""
    import jaxgran
    scene, _, state = piles[0]
    c = jaxgran.init_contacts(scene, state, Solver()).contacts
    vmax = max(float(np.max(np.linalg.norm(np.asarray(s.v, float), axis=-1))) for _, _, s in piles)
    # seed 0's own sizes (they hold headroom): its built program is then reused; a seed that
    # needs more overflows and simulate regrows its buffers
    caps = dict(max_neighbors=c.max_neighbors, max_per_cell=c.max_per_cell, max_colors=c.max_colors)
    return caps, vmax, float(np.max(np.asarray(scene.radius, float)))


def _pile_point(piles, ed_runs, solver, t_end, every, capacities):
    caps, vmax, rmax = capacities
    # the skin simulate would choose (0.4 r_max, or three steps of the fastest particle), fixed
    solver = solver.replace(skin=max(0.4 * rmax, 3.0 * vmax * solver.dt), **caps)
    cd_runs, walls, compiles, sweeps, overlap = [], [], [], [], []
    k_every = int(round(every / solver.dt))
    for scene, params, state in piles:
        kw = dict(every=every, record=PILE_RECORD, chunk_steps=k_every)
        # a one-interval run compiles the chunk program the whole run then reuses
        t0 = time.perf_counter()
        _simulate(scene, params, state, solver, every, **kw)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, rec = _simulate(scene, params, state, solver, t_end, **kw)
        wall = time.perf_counter() - t0
        cd_runs.append(rec)
        walls.append(wall)
        compiles.append(max(first - wall * every / t_end, 0.0))
        sweeps.append(rec["info"]["mean_sweeps"])
        overlap.append(rec["info"]["max_overlap"] / D)
    errs = pile_errors(cd_runs, ed_runs, piles[0][0], t_end, every)
    return errs, dict(wall_s=float(np.mean(walls)), compile_s=float(np.mean(compiles)),
                      mean_sweeps=float(np.mean(sweeps)), max_overlap_d=float(np.max(overlap)))


# ------------------------------------------------------------------ front and choice


def pareto_front(cost, error) -> np.ndarray:
    """Boolean mask of the points no other point beats in both ``cost`` and ``error``
    (lower is better; NaN points are never on the front).  Ties: equal points are all kept."""
    c, e = np.asarray(cost, float), np.asarray(error, float)
    if c.shape != e.shape or c.ndim != 1:
        raise ValueError(f"cost and error must be 1-d of one length, got shapes {c.shape} and {e.shape}")
    ok = np.isfinite(c) & np.isfinite(e)
    front = np.zeros(c.shape, bool)
    for i in np.flatnonzero(ok):
        beaten = ok & (c <= c[i]) & (e <= e[i]) & ((c < c[i]) | (e < e[i]))
        front[i] = not beaten.any()
    return front


def pick(rows, below, case: str = "pile:score"):
    """The cheapest point (by ``wall_s``) below ``below``, or None: a float bounds ``case``'s
    error; a dict {pile error: bound} (``threshold``) bounds every pile error of a point."""
    if isinstance(below, dict):
        ok = [p["score"] for p in _pile_points(rows).values() if "score" in p
              and all(k in p and np.isfinite(p[k]["error"]) and p[k]["error"] < b for k, b in below.items())]
    else:
        ok = [r for r in rows if r["case"] == case and np.isfinite(r["error"]) and r["error"] < below]
    return min(ok, key=lambda r: r["wall_s"]) if ok else None


# ------------------------------------------------------------------ the command


def run(out: str, *, quick: bool = False, preset: str = "b", knobs: dict | None = None, base: dict | None = None,
        cases=None, n: int | None = None, t_end: float | None = None, seeds=None, every: float = 1e-3,
        tc: float = REFERENCE_TC, pile: bool = True, null_reps: int | None = None, write_docs: str | None = None,
        log=print) -> list:
    """Run the grid and write ``out/accuracy-<preset>.csv`` (``COLUMNS``, one row per point
    and case), ``out/accuracy-<preset>.png`` (the chart), ``out/accuracy-<preset>.md``
    (the table, ``write_table``) and ``out/accuracy-<preset>.json`` (the run's settings, the
    ``meta`` of ``write_table``), after every point.  Returns the rows (dicts).

    ``quick``: ``QUICK_KNOBS`` around ``QUICK_BASE``, the cases ``QUICK_CASES``, a pile of
    120 spheres for 0.02 s, seeds 0 and 1; else ``KNOBS`` around ``BASE``, every case, the
    paper's pile (1562 spheres) for 0.1 s, seeds 0-2.  ``knobs``/``base``/``cases``/``n``/
    ``t_end`` (s)/``seeds`` (an int: 0..k-1, or a sequence) override either.  ``pile=False``
    skips the pile (closed forms only).  ``every`` (s): the pile's recording interval;
    ``tc`` (s): the ED reference's TC model (``REFERENCE_TC``).  ``null_reps``: repetitions of
    ED against itself (``null_errors``; default 2 quick, else ``NULL_REPS``; 0: none).
    ``knobs={}`` runs only the references (ED and its null).  ``write_docs``: a Markdown
    file to splice the table into (``splice``; the table of docs/accuracy.md is made so).
    """
    if preset not in scenes.PRESETS:
        raise ValueError(f"preset must be one of {sorted(scenes.PRESETS)}, got {preset!r}")
    knobs = knobs if knobs is not None else (QUICK_KNOBS if quick else KNOBS)
    base = base if base is not None else (QUICK_BASE if quick else BASE)
    cases = tuple(cases if cases is not None else (QUICK_CASES if quick else CASES))
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise ValueError(f"unknown case(s) {bad}; the cases are {sorted(CASES)}")
    n = n if n is not None else (120 if quick else scenes.PAPER_N)
    t_end = t_end if t_end is not None else (0.02 if quick else 0.1)
    seeds = seeds if seeds is not None else (2 if quick else 3)
    null_reps = null_reps if null_reps is not None else (2 if quick else NULL_REPS)
    if isinstance(null_reps, bool) or not isinstance(null_reps, (int, np.integer)) or null_reps < 0:
        raise ValueError(f"null_reps must be an int >= 0, got {null_reps!r}")
    seeds = tuple(range(seeds)) if isinstance(seeds, (int, np.integer)) else tuple(seeds)
    if pile and len(seeds) < 2:
        raise ValueError(f"the pile's errors need two seeds or more, got seeds={seeds!r}")
    pts = points(knobs, base)
    for _, s in pts:
        _solver(s)                       # bad settings fail before anything runs
        if pile and abs(every / s["dt"] - round(every / s["dt"])) > 1e-6 * every / s["dt"]:
            raise ValueError(f"dt = {s['dt']!r} s must divide the pile's recording interval every = {every!r} s")

    rows, done = [], {}
    meta = dict(preset=preset, n=n, t_end=t_end, seeds=seeds, every=every, tc=tc, quick=quick,
                null_dv=NULL_DV, null_reps=int(null_reps) if pile else 0)
    peers(log)
    if pile:
        piles, ed_runs, ed_wall = _pile_setup(preset, n, seeds, t_end, every, tc, log)
        capacities = _capacities(piles)
        rows.append(_reference_row("ed", "pile:ed", math.nan, ed_wall))
        for rep, errs in enumerate(null_errors(piles, ed_runs, t_end, every, tc, reps=null_reps, log=log)
                                   if null_reps else ()):
            rows += [_reference_row("ed-null", f"null:{k}", v, ed_wall, rep) for k, v in errs.items()]
    for knob, s in pts:
        key = _key(s)
        if key not in done:
            solver, found = _solver(s), []
            for c in cases:
                found.append((c, case_error(c, solver)))
            if pile:
                errs, cost = _pile_point(piles, ed_runs, solver, t_end, every, capacities)
                found += [(f"pile:{k}", dict(error=v, **cost)) for k, v in errs.items()]
            done[key] = found
            log(f"dt {s['dt']:g} sweeps {s['sweeps']} tol {s['tol']:g} accelerate {s['accelerate']}: "
                + ", ".join(f"{c} {r['error']:.3g}" for c, r in found))
        for c, r in done[key]:
            rows.append(dict(knob=knob, **s, case=c, **r, rep=0))
        # after every point: a long grid stopped early keeps what it measured
        _write(out, preset, rows, meta)
    log("\n".join(_write(out, preset, rows, meta)))
    if write_docs:
        splice(write_docs, write_table(rows, meta), preset)
    return rows


def _reference_row(knob, case, error, wall_s, rep=0):
    return dict(knob=knob, dt=math.nan, sweeps=0, tol=math.nan, accelerate=False, case=case, error=error,
                wall_s=wall_s, compile_s=0.0, mean_sweeps=math.nan, max_overlap_d=math.nan, rep=rep)


MERGE_MATCH = ("preset", "n", "t_end", "seeds", "every", "tc", "quick")
"""The settings two runs must share to be merged (``merge``)."""


def merge(out: str, preset: str, sources, *, write_docs: str | None = None, log=print) -> tuple:
    """Join the outputs of several ``run``s of one preset and pile, each over some of the
    knobs (``knobs=``; e.g. run side by side, one per core), into one CSV, chart and table in
    ``out``, as one ``run`` over all of them would write.  The runs must share the settings
    ``MERGE_MATCH``.  A point measured by more than one run (the base point sits on every
    knob's curve) keeps the first run's figures, as one run reuses them; the ED row is the
    first run's, the null ("ed-null" rows, ED against itself) the first run's that has one.  ``write_docs``: as for ``run``.  Returns the paths written."""
    rows, done, meta0, ed, null = [], {}, None, None, []
    for src in sources:
        stem = os.path.join(src, f"accuracy-{preset}")
        with open(stem + ".json") as f:
            meta = json.load(f)
        meta["seeds"] = tuple(meta["seeds"])
        if meta0 is None:
            meta0 = meta
        bad = [k for k in MERGE_MATCH if meta.get(k) != meta0.get(k)]
        if bad:
            raise ValueError(f"cannot merge {src!r}: its {', '.join(f'{k}={meta.get(k)!r}' for k in bad)} differ from "
                             f"the first run's ({', '.join(f'{k}={meta0.get(k)!r}' for k in bad)})")
        for r in read_csv(stem + ".csv"):
            if r["knob"] == "ed":
                ed = ed or r
                continue
            if r["knob"] == "ed-null":
                if not null or null[0]["_src"] == src:
                    null.append({**r, "_src": src})
                continue
            key = (_key(r), r["case"])
            r = {**done[key], "knob": r["knob"]} if key in done else done.setdefault(key, r)
            rows.append(r)
    if meta0 is None:
        raise ValueError("merge needs at least one source directory")
    log(f"merged {len(sources)} runs of preset {preset}: {len(rows)} rows")
    null = [{k: v for k, v in r.items() if k != "_src"} for r in null]
    rows = ([ed] if ed else []) + null + rows
    meta0["null_reps"] = len({r["rep"] for r in null})
    paths = _write(out, preset, rows, meta0)
    if write_docs:
        splice(write_docs, write_table(rows, meta0), preset)
    return paths


def _write(out, preset, rows, meta):
    os.makedirs(out, exist_ok=True)
    stem = os.path.join(out, f"accuracy-{preset}")
    with io.atomic_write(stem + ".csv", "w") as f:
        _write_csv(f, rows)
    io.atomic_savefig(chart(rows, meta), stem + ".png", dpi=110)
    with io.atomic_write(stem + ".md", "w") as f:
        f.write(write_table(rows, meta))
    with io.atomic_write(stem + ".json", "w") as f:      # the run's settings, for write_table
        json.dump({**meta, "seeds": list(meta["seeds"])}, f)
    return stem + ".csv", stem + ".png", stem + ".md"


def _write_csv(f, rows):
    w = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in COLUMNS})


def read_csv(path) -> list:
    """The rows of a CSV ``run`` wrote, with numbers as floats/ints and accelerate as bool."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in ("dt", "tol", "error", "wall_s", "compile_s", "mean_sweeps", "max_overlap_d"):
            r[k] = float(r[k])
        r["sweeps"] = int(r["sweeps"])
        r["accelerate"] = r["accelerate"] == "True"
        r["rep"] = int(r.get("rep") or 0)        # absent in CSVs written before the null
    return rows


REFERENCE_KNOBS = ("ed", "ed-null")
"""The ``knob`` of rows that are no point of the grid: ED's time, ED against itself."""


def _pile_points(rows) -> dict:
    """{point key: {pile error or "score": its row}} of the grid's points in ``rows``."""
    out = {}
    for r in rows:
        if r["knob"] not in REFERENCE_KNOBS and r["case"].startswith("pile:"):
            out.setdefault(_key(r), {})[r["case"][5:]] = r
    return out


def _null(rows) -> list:
    """The null's repetitions as dicts of its errors (``PILE_ERRORS`` and ``score``)."""
    reps = {}
    for r in rows:
        if r["knob"] == "ed-null":
            reps.setdefault(r["rep"], {})[r["case"].split(":", 1)[1]] = r["error"]
    return [reps[k] for k in sorted(reps)]


def _label(r):
    return f"dt {r['dt']:g}, {r['sweeps']} sw, tol {r['tol']:g}" + (", acc" if r["accelerate"] else "")


def write_table(rows, meta: dict) -> str:
    """Markdown: one line per distinct point (the pile's errors over ED's spread, the worst
    closed-form error, the wall times), the Pareto front starred, and the presets' picks."""
    by_point = {}
    for r in rows:
        if r["knob"] in REFERENCE_KNOBS:
            continue
        by_point.setdefault(_key(r), {})[r["case"]] = r
    ed = [r for r in rows if r["knob"] == "ed"]
    null = _null(rows)
    pile = any("pile:score" in p for p in by_point.values())
    keys = list(by_point)
    score = [by_point[k]["pile:score"]["error"] if pile else math.nan for k in keys]
    wall = [by_point[k]["pile:score"]["wall_s"] if pile else math.nan for k in keys]
    front = pareto_front(wall, score) if pile else np.zeros(len(keys), bool)
    closed = [c for c in CASES if any(c in p for p in by_point.values())]
    head = ["dt (s)", "sweeps", "tol (m/s)", "acc."]
    if pile:
        head += [f"pile {k}" for k in PILE_ERRORS] + ["pile score", "pile s", "front"]
    head += [f"{c} err" for c in closed] + (["closed-form s"] if closed else [])
    seeds = meta.get("seeds", ())
    lines = [f"### Accuracy against cost, preset ({meta['preset']})", "",
             f"Generated by `jaxgran accuracy` ({'quick' if meta.get('quick') else 'full'} settings; knobs "
             f"varied: {', '.join(dict.fromkeys(r['knob'] for r in rows if r['knob'] not in REFERENCE_KNOBS))}). "
             + (f"Pile: {meta['n']} spheres, 0-{meta['t_end']:g} s, seeds {', '.join(map(str, seeds))}; pile "
                "errors are CD-ED distances over the ED seed-to-seed spread (below 1: as good as another seed). "
                if pile else "No pile. ")
             + "Closed-form errors are relative. Times are warm wall seconds (compile apart)."
             + (f" ED on the pile: {ed[0]['wall_s']:.3g} s." if ed else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, k in enumerate(keys):
        p = by_point[k]
        cells = [f"{k[0]:g}", str(k[1]), f"{k[2]:g}", "yes" if k[3] else "no"]
        if pile:
            cells += [f"{p[f'pile:{e}']['error']:.3g}" for e in PILE_ERRORS]
            cells += [f"{score[i]:.3g}", f"{wall[i]:.3g}", "*" if front[i] else ""]
        cells += [f"{p[c]['error']:.2e}" if c in p else "" for c in closed]
        cells += [f"{np.nansum([p[c]['wall_s'] for c in closed if c in p]):.3g}"] if closed else []
        lines.append("| " + " | ".join(cells) + " |")
    if null:
        span = lambda k: f"{min(e[k] for e in null):.3g}-{max(e[k] for e in null):.3g}"
        lines += ["", f"ED against itself ({len(null)} reruns of every pile from velocities perturbed by "
                      f"{meta.get('null_dv', NULL_DV):g} m/s, scored as the points are): "
                  + ", ".join(f"{k} {span(k)}" for k in PILE_ERRORS) + f"; score {span('score')}, median "
                  f"{float(np.median([e['score'] for e in null])):.3g}. Within ED's spread: "
                  + ", ".join(f"{k} < {b:.3g}" for k, b in threshold(rows).items())
                  + " (each error's largest value here, at least 1)."]
    if pile:
        lines.append("")
        for name, below in (("quick", 3.0), ("paper", threshold(rows)), ("reference", 0.1)):
            r = pick(rows, below)
            rule = "every pile error within ED's spread" if name == "paper" else f"pile score < {below:g}"
            lines.append(f"- cheapest point with {rule} (`{name}`): "
                         + (f"{_label(r)}, {r['wall_s']:.3g} s" if r else "none in this grid"))
    return "\n".join(lines) + "\n"


def presets_table(rows_by_preset: dict) -> str:
    """Markdown: each ``Solver.preset``'s point in the charts ``rows_by_preset`` ({pile preset:
    rows}, e.g. both presets' CSVs): its pile score, whether every pile error lies within ED's
    spread (``threshold``), its wall time; and ED's time.  A preset not measured is marked so."""
    from ._types import SOLVER_PRESETS
    names = sorted(rows_by_preset)
    head = (["`Solver.preset`", "dt (s)", "sweeps"] + [f"pile score ({p})" for p in names]
            + ["within ED's spread"] + [f"0.1 s fall ({p}), s" for p in names])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in SOLVER_PRESETS.items():
        key = _key({"tol": 0.0, "accelerate": False, **s})
        errs = {p: _pile_points(rows).get(key, {}) for p, rows in rows_by_preset.items()}
        score = [f"{errs[p]['score']['error']:.3g}" if "score" in errs[p] else "not measured" for p in names]
        inside = [all(errs[p][k]["error"] < b for k, b in threshold(rows_by_preset[p]).items())
                  if set(PILE_ERRORS) <= set(errs[p]) else None for p in names]
        within = ("not measured" if None in inside else
                  " / ".join(f"({p}) {'yes' if ok else 'no'}" for p, ok in zip(names, inside)))
        wall = [f"{errs[p]['score']['wall_s']:.3g}" if "score" in errs[p] else "–" for p in names]
        lines.append("| " + " | ".join([f"`{name}`", f"{s['dt']:g}", str(s["sweeps"])] + score + [within] + wall) + " |")
    ed = [next((r["wall_s"] for r in rows_by_preset[p] if r["knob"] == "ed"), math.nan) for p in names]
    lines.append("| ED (`jaxgran.ed`, the charts' reference) | – | – | " + " | ".join("–" for _ in names) + " | – | "
                 + " | ".join(f"{w:.3g}" for w in ed) + " |")
    return "\n".join(lines) + "\n"


def splice(doc: str, table: str, preset: str) -> str:
    """Write ``table`` into the file ``doc`` between the lines ``<!-- begin accuracy-<preset> -->``
    and ``<!-- end accuracy-<preset> -->`` (appended if absent), atomically; returns ``doc``."""
    begin, end = f"<!-- begin accuracy-{preset} -->", f"<!-- end accuracy-{preset} -->"
    text = open(doc).read() if os.path.exists(doc) else ""
    block = f"{begin}\n{table.rstrip()}\n{end}"
    if begin in text and end in text:
        text = text[:text.index(begin)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + ("\n\n" if text else "") + block + "\n"
    with io.atomic_write(doc, "w") as f:
        f.write(text)
    return doc


def chart(rows, meta: dict):
    """The chart: error against warm wall time, one curve per knob, the Pareto front circled,
    ED's time as a vertical line; the pile's score (left) and the worst closed-form error (right)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(12.0, 5.0), layout="constrained")
    axes = fig.subplots(1, 2)
    pts = [r for r in rows if r["knob"] not in REFERENCE_KNOBS]
    colours = dict(zip(BASE, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    by_point = {}
    for r in pts:
        by_point.setdefault((r["knob"], _key(r)), []).append(r)
    panels = ((axes[0], "pile:score", "pile error / ED seed spread (largest of five)"),
              (axes[1], None, "worst closed-form relative error"))
    for ax, case, ylabel in panels:
        xs, ys = [], []
        for knob in BASE:
            line = []
            for (k, key), rs in by_point.items():
                if k != knob:
                    continue
                if case:
                    hit = [r for r in rs if r["case"] == case]
                    if not hit:
                        continue
                    line.append((hit[0]["wall_s"], hit[0]["error"], key))
                else:
                    closed = [r for r in rs if not r["case"].startswith("pile:") and np.isfinite(r["error"])]
                    if closed:
                        line.append((sum(r["wall_s"] for r in closed), max(r["error"] for r in closed), key))
            # along the knob's values, so that the curve shows what turning it does
            line.sort(key=lambda p: p[2][list(BASE).index("sweeps" if knob == "accelerate" else knob)])
            if line:
                ax.plot([p[0] for p in line], [p[1] for p in line], "o-", color=colours[knob], label=knob, ms=4)
                for w, e, key in line:
                    value = {"dt": f"{key[0]:g}", "sweeps": str(key[1]), "tol": f"{key[2]:g}",
                             "accelerate": f"{key[1]} acc" if key[3] else "off"}[knob]
                    ax.annotate(value, (w, e), fontsize=6, xytext=(3, 3), textcoords="offset points",
                                color=colours[knob])
                xs += [p[0] for p in line]
                ys += [p[1] for p in line]
        if xs:
            front = pareto_front(xs, ys)
            fx, fy = np.asarray(xs)[front], np.asarray(ys)[front]
            order = np.argsort(fx)
            ax.plot(fx[order], fy[order], "k--", lw=0.8, zorder=0)
            ax.scatter(fx, fy, s=90, facecolors="none", edgecolors="k", label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())     # the decades only: minor labels overlap
        ax.set_xlabel("wall time, s (warm, compile apart)")
        ax.set_ylabel(ylabel)
    ed = [r for r in rows if r["knob"] == "ed"]
    if ed:
        axes[0].axvline(ed[0]["wall_s"], color="gray", lw=1.2, label=f"ED engine ({ed[0]['wall_s']:.3g} s)")
        axes[0].axhline(1.0, color="gray", lw=0.6, ls=":")
    null = [e["score"] for e in _null(rows)]
    if null:
        axes[0].axhspan(min(null), max(null), color="gray", alpha=0.15, lw=0,
                        label=f"ED against itself ({len(null)} reruns): {min(null):.2g}-{max(null):.2g}")
    for ax in axes:
        if ax.has_data():
            ax.legend(fontsize=7)
    fig.suptitle(f"Accuracy against cost, preset ({meta['preset']}): pile of {meta['n']} spheres, "
                 f"0-{meta['t_end']:g} s, seeds {', '.join(map(str, meta['seeds']))}", fontsize=10)
    return fig


def peers(log=print) -> dict:
    """Optional peer engines: pymunk if importable (never required).  Returns {name: note}."""
    out = {}
    try:
        import pymunk  # noqa: F401  (optional peer: only whether it is there)
    except ImportError:
        out["pymunk"] = "not installed"
    else:
        out["pymunk"] = ("installed, not run: its contact law (restitution and Coulomb friction) cannot "
                         "express the paper's maximum tangential restitution beta0")
    log(f"pymunk: {out['pymunk']}")
    out["LMGC90"] = ("quoted, not run: the paper's 0.1 s fall took 30 s at dt 1e-4 and 116-130 s at dt 2e-5 "
                     "on the development machine")
    return out

"""The paper's experiment end to end: run a preset with either engine, make its figures,
and cross-check contact dynamics against event-driven dynamics on the same piles.

    scene, params, final, rec, meta = jaxgran.paper.run("b", "ed")   # a PaperRun
    paths = jaxgran.paper.write_figures(rec, scene, "b", "ed", out="figs")
    table = jaxgran.paper.crosscheck("b", seeds=3, out="xcheck")

Both engines start from the same relaxed pile (``scenes.falling_pile``, bottom
removed at t = 0) and record the same things every ``every`` s, so that every
observable (``jaxgran.observables``) and figure (``jaxgran.figures``) is
computed by one code path from either engine's records.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any, NamedTuple

import numpy as np

from . import figures, io
from . import observables as ob
from ._run import CD_RECORDABLE
from .records import need
from . import scenes
from .accuracy import REFERENCE_TC

__all__ = ["run", "PaperRun", "make_figure", "write_figures", "figure_times", "paper_particles", "crosscheck", "compare",
           "paper_solver", "PAPER_T_END", "ENGINES", "FIGURE_TIMES"]

PAPER_T_END = 0.1
"""s; the paper's figures cover the fall up to 0.08-0.1 s."""
ENGINES = ("cd", "ed")
RECORD = CD_RECORDABLE   # what both engines record

# The times the paper shows, per figure and preset (s).  Fig. 1a: the caption says
# 0.06 s, the text 0.04 s; Fig. 7b names no times: the 1 ms steps of the momentum
# wave before the dynamic arch (0.056 s).
FIGURE_TIMES = {
    1: {"a": (0.04, 0.06), "b": (0.048, 0.056, 0.060, 0.068)},
    5: {"a": (0.05, 0.06, 0.08), "b": (0.05, 0.06, 0.08)},
    6: {"a": (0.02, 0.05, 0.06), "b": (0.02, 0.05, 0.06)},
    7: {"a": (0.04,), "b": (0.052, 0.054, 0.056, 0.058)},
}


paper_particles = scenes.tracked_particles
"""The tracked particles of a pile of n spheres (``scenes.tracked_particles``)."""


class PaperRun(NamedTuple):
    """What ``run`` returns; unpacks as ``scene, params, final, records, meta``."""

    scene: Any
    params: Any
    final: Any       # the State at t_end
    records: dict    # the run's records (layout: jaxgran._run)
    meta: dict       # JSON-ready settings and wall time


def figure_times(number: int, preset: str, t_end: float, every: float) -> tuple:
    """The paper's times for figure ``number`` that a run to ``t_end`` has; if none
    (a short run), up to four times spread over the run, on the output grid."""
    want = FIGURE_TIMES.get(number, {}).get(preset, ())
    have = tuple(t for t in want if t <= t_end * (1 + 1e-9))
    if have:
        return have
    k = int(round(t_end / every))
    picks = sorted({max(1, int(round(k * f))) for f in (0.25, 0.5, 0.75, 1.0)})
    return tuple(j * every for j in picks)


def _check_engine(engine):
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")


def run(preset: str = "b", engine: str = "cd", *, n: int = scenes.PAPER_N, seed: int = 0,
        t_end: float = PAPER_T_END, every: float = 1e-3, dt: float | None = None, sweeps: int | None = None,
        tc: float = 1e-5, progress: bool | None = None, **param_overrides) -> PaperRun:
    """One falling pile: a ``PaperRun`` (scene, params, final, records, meta).

    The relaxed pile of ``scenes.falling_pile(preset, n=n, seed=seed)`` (bottom
    removed) run to ``t_end`` (s) with ``engine`` "cd" (``jaxgran.simulate``,
    ``Solver(dt, sweeps)``) or "ed" (``jaxgran.ed.simulate`` with the TC model
    ``tc``), recording states, impacts, impulses and wall impulses every
    ``every`` s; ``dt``/``sweeps`` None take ``Solver.preset("paper")``'s.
    ``meta`` is a JSON-ready dict of the run's settings and wall
    time.  Figure k needs ``every <= figures.required_every(k)``.  ``progress``:
    a progress bar (None: for runs longer than 2 s; see ``jaxgran.simulate``).
    """
    _check_engine(engine)
    scene, params, state = scenes.falling_pile(preset, n=n, seed=seed, **param_overrides)
    t0 = time.perf_counter()
    if engine == "cd":
        import jaxgran
        solver = paper_solver(dt, sweeps)
        dt, sweeps = solver.dt, solver.sweeps
        final, rec = jaxgran.simulate(scene, params, state, solver, t_end, record=RECORD, every=every,
                                      progress=progress)
        settings = dict(dt=dt, sweeps=sweeps, x64=bool(np.asarray(state.x).dtype == np.float64))
    else:
        from . import ed
        final, rec = ed.simulate(scene, params, state, t_end, tc=tc, record=RECORD, every=every,
                                 progress=progress)
        settings = dict(tc=tc, n_collisions=rec["info"]["n_collisions"], n_wall_collisions=rec["info"]["n_wall_collisions"])
    wall = time.perf_counter() - t0
    meta = dict(preset=preset, engine=engine, n=n, seed=seed, t_end=t_end, every=every, wall_seconds=wall,
                params={k: float(getattr(params, k)) for k in
                        ("eps", "eps_wall", "mu", "mu_wall", "beta0", "beta0_wall")}, **settings)
    return PaperRun(scene, params, final, rec, meta)


def paper_solver(dt=None, sweeps=None):
    """``Solver.preset("paper")`` with ``dt``/``sweeps`` replaced where given (not None)."""
    from ._types import Solver
    return Solver.preset("paper", **{k: v for k, v in (("dt", dt), ("sweeps", sweeps)) if v is not None})


def _figure_args(number, records, scene, preset, t_end, every):
    n = np.shape(scene.radius)[0]
    tracked = paper_particles(n)
    if number in (1, 5, 6, 7):
        times = figure_times(number, preset, t_end, every)
        if number == 6:  # pp needs the whole 5 ms window inside the run
            window = 5e-3 if t_end >= 5e-3 + every else every
            times = tuple(t for t in times if t + window <= t_end + 1e-12) or (0.0,)
            return (records, scene, times), dict(window=window)
        if number == 7:  # the velocity change needs the ms before each time
            times = tuple(max(t, every) for t in times)
        kw = dict(highlight=tracked[:1]) if number == 1 else {}
        return (records, scene, times), kw
    if number == 2:
        return (records, scene), dict(particle=tracked[0])
    return (records, scene), dict(particles=tracked)


def make_figure(number: int, records, scene, preset: str, engine: str):
    """Figure ``number`` (1-7) of a run at the paper's times (``figure_times``):
    ``(matplotlib Figure, dict of the data behind it)``."""
    t_end = float(records["t"][-1])
    every = float(records["t"][1] - records["t"][0]) if len(records["t"]) > 1 else t_end
    args, kw = _figure_args(number, records, scene, preset, t_end, every)
    fig, data = figures.FIGURES[number](*args, **kw)
    fig.suptitle(f"Fig. {number}, preset ({preset}), {engine.upper()}", fontsize=9)
    return fig, data


def write_figures(records, scene, preset: str, engine: str, out: str, numbers=tuple(figures.FIGURES),
                  meta: dict | None = None, dpi: int = 110) -> list:
    """Write figures ``numbers`` of a run as ``out/figure<k>-<preset>-<engine>.png``
    (``dpi`` dots per inch) with the data behind each in ``.npz`` beside it (no
    pickle); returns the paths."""
    paths = []
    for k in numbers:
        fig, data = make_figure(k, records, scene, preset, engine)
        stem = os.path.join(out, f"figure{k}-{preset}-{engine}")
        paths.append(io.atomic_savefig(fig, stem + ".png", dpi=dpi))
        with io.atomic_write(stem + ".npz") as f:
            np.savez(f, **data, __meta__=np.array(json.dumps(meta or {})))
        paths.append(stem + ".npz")
    return paths


# ---------------------------------------------------------------- cross-check


def compare(rec_cd, rec_ed, scene, *, times=(0.02, 0.04, 0.06, 0.08), window: float = 5e-3) -> dict:
    """How far a CD run and an ED run of the same pile agree (all floats, SI units).

    com_z_max_diff:   max over output times of |z_cm^CD - z_cm^ED|, m;
    com_vz_max_diff:  the same for the mean vertical velocity, m/s;
    fall_cd, fall_ed: the drop of the centre of mass over the run, m;
    wall_impulse_cd/ed: the total vertical impulse of the side walls on the
        particles (minus the records' wall_impulse), kg m/s: the wall friction's braking;
    kinetic_l1_t:     relative L1 distance of the K(z) profiles at each time t,
        sum |K_cd - K_ed| / sum K_ed over layers both have;
    pressure_l1_t:    the same for pp(z) over [t, t + window);
    transfer_cd/ed:   mean momentum-transfer rate (units of the particle weight), the
        engine-independent counterpart of the collision rate;
    crack_cd/ed_t, crack_cd/ed_z: time (s) and height (m) of the first crack (NaN if none).
    """
    out = {}
    c_cd, c_ed = ob.centre_of_mass(rec_cd, scene), ob.centre_of_mass(rec_ed, scene)
    if c_cd["z"].shape != c_ed["z"].shape or not np.allclose(rec_cd["t"], rec_ed["t"], atol=1e-9):
        raise ValueError("the two runs must share their output times")
    out["com_z_max_diff"] = float(np.max(np.abs(c_cd["z"] - c_ed["z"])))
    out["com_vz_max_diff"] = float(np.max(np.abs(c_cd["v_z"] - c_ed["v_z"])))
    out["fall_cd"] = float(c_cd["z"][0] - c_cd["z"][-1])
    out["fall_ed"] = float(c_ed["z"][0] - c_ed["z"][-1])
    for name, rec in (("cd", rec_cd), ("ed", rec_ed)):
        w = need(rec, "wall_impulse")
        out[f"wall_impulse_{name}"] = float(-np.sum(w[:, :2, 1]))
        out[f"transfer_{name}"] = float(np.mean(ob.momentum_transfer_rate(rec, scene)))
        crack = ob.first_crack(rec, scene)
        out[f"crack_{name}_t"] = crack.t if crack else math.nan
        out[f"crack_{name}_z"] = crack.z if crack else math.nan
    t_last = float(rec_ed["t"][-1])
    for t in times:
        if t > t_last + 1e-12:
            continue
        out[f"kinetic_l1_{t:g}"] = _profile_l1(rec_cd, rec_ed, lambda r, z0, z1: ob.kinetic_profile(
            r, t, z0=z0, z1=z1)[1], t)
        if t + window <= t_last + 1e-12:
            out[f"pressure_l1_{t:g}"] = _profile_l1(rec_cd, rec_ed, lambda r, z0, z1: ob.pressure_profile(
                r, t, window=window, z0=z0, z1=z1, scene=scene)[1], t)
    return out


def _profile_l1(rec_cd, rec_ed, profile, t):
    z = np.concatenate([need(r, "x")[ob.frame_index(r, t), :, 1] for r in (rec_cd, rec_ed)])
    z0, z1 = float(z.min()) - 1e-9, float(z.max()) + 1e-9
    a, b = profile(rec_cd, z0, z1), profile(rec_ed, z0, z1)
    both = np.isfinite(a) & np.isfinite(b)
    den = float(np.sum(np.abs(b[both])))
    return float(np.sum(np.abs(a[both] - b[both])) / den) if den > 0 else math.nan


def crosscheck(preset: str = "b", seeds: int = 3, out: str = "jaxgran-crosscheck", *, n: int = scenes.PAPER_N,
               t_end: float = PAPER_T_END, every: float = 1e-3, dt: float | None = None,
               sweeps: int | None = None, tc: float = REFERENCE_TC, progress: bool | None = None, log=print) -> dict:
    """Run both engines on the relaxed piles of seeds 0..seeds-1 and compare them.

    ED runs with the TC model at ``tc`` (default: ED converged in tc, ``accuracy.REFERENCE_TC``;
    ED's own 1e-5 s would move its fall by 3-4 mm and be reported as CD's difference).  The
    figures (``run``) keep ED's default.

    Writes into ``out``: ``crosscheck-<preset>.md`` (the table: ``compare`` per
    seed, and for scale the same distances between the ED runs of two seeds:
    chaos makes single trajectories diverge, so CD-ED agreement is judged
    against ED-ED spread), ``crosscheck-<preset>.png`` (overlays: centre-of-mass
    height and velocity, side-wall impulse against time, K(z) and pp(z)), and
    ``crosscheck-<preset>.npz`` (the numbers, no pickle).  Returns
    ``{"rows": [...], "ed_spread": {...} or None, "paths": [...]}``.
    """
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be an int >= 1, got {seeds!r}")
    solver = paper_solver(dt, sweeps)       # None: the "paper" preset's
    dt, sweeps = solver.dt, solver.sweeps
    runs, rows = [], []
    for s in range(seeds):
        pair = {}
        for engine in ("ed", "cd"):
            result = run(preset, engine, n=n, seed=s, t_end=t_end, every=every, dt=dt, sweeps=sweeps, tc=tc,
                         progress=progress)
            scene, pair[engine] = result.scene, result.records
            log(f"seed {s}: {engine.upper()} {result.meta['wall_seconds']:.1f} s")
        runs.append(pair)
        rows.append({"seed": s, **compare(pair["cd"], pair["ed"], scene)})
    spread = compare(runs[1]["ed"], runs[0]["ed"], scene) if seeds > 1 else None
    os.makedirs(out, exist_ok=True)
    stem = os.path.join(out, f"crosscheck-{preset}")
    text = _table(preset, n, t_end, dt, sweeps, tc, rows, spread)
    with io.atomic_write(stem + ".md", "w") as f:
        f.write(text)
    fig = _overlay(runs, scene, preset)
    png = io.atomic_savefig(fig, stem + ".png", dpi=110)
    keys = sorted(rows[0])
    with io.atomic_write(stem + ".npz") as f:
        np.savez(f, keys=np.array(keys), rows=np.array([[r[k] for k in keys] for r in rows], float),
                 **{f"{e}_seed{s}_{q}": ob.centre_of_mass(p[e], scene)[q]
                    for s, p in enumerate(runs) for e in ("cd", "ed") for q in ("t", "z", "v_z")})
    log(text)
    return {"rows": rows, "ed_spread": spread, "paths": [stem + ".md", png, stem + ".npz"]}


def _table(preset, n, t_end, dt, sweeps, tc, rows, spread):
    """Markdown: the distances (with the ED seed-to-seed spread beside them), then
    each engine's own numbers as "CD / ED" per seed."""
    dist = [k for k in rows[0] if k.startswith(("com_", "kinetic_", "pressure_"))]
    head = ["quantity"] + [f"seed {r['seed']}" for r in rows] + (["ED seed 1 vs ED seed 0"] if spread else [])
    lines = [f"# CD against ED, preset ({preset}), {n} spheres, 0-{t_end:g} s",
             "", f"CD: dt = {dt:g} s, {sweeps} sweeps; ED: TC model tc = {tc:g} s.  The first rows are distances "
             "between the CD and the ED run of one seed; the last column gives the same distance between the ED "
             "runs of two seeds, the spread that chaos alone gives.  Then each engine's own numbers, CD / ED "
             "(fall: m; wall impulse: kg m/s; transfer: particle weights; crack: s and m, nan if none).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in dist:
        cells = [f"{r[k]:.4g}" for r in rows] + ([f"{spread[k]:.4g}"] if spread else [])
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    for name, cd, ed_ in (("fall", "fall_cd", "fall_ed"), ("wall_impulse", "wall_impulse_cd", "wall_impulse_ed"),
                          ("transfer", "transfer_cd", "transfer_ed"), ("crack_t", "crack_cd_t", "crack_ed_t"),
                          ("crack_z", "crack_cd_z", "crack_ed_z")):
        cells = [f"{r[cd]:.4g} / {r[ed_]:.4g}" for r in rows] + (["-"] if spread else [])
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _overlay(runs, scene, preset):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 7.0), layout="constrained")
    ax = fig.subplots(2, 3)
    colours = {"cd": "tab:blue", "ed": "tab:red"}
    for s, pair in enumerate(runs):
        for e, rec in pair.items():
            c = ob.centre_of_mass(rec, scene)
            style = dict(color=colours[e], alpha=1.0 if s == 0 else 0.45, lw=1.2,
                         label=f"{e.upper()} seed {s}" if s < 2 else None)
            ax[0, 0].plot(c["t"], c["z"] * 1e3, **style)
            ax[0, 1].plot(c["t"], c["v_z"], **style)
            w = -np.cumsum(need(rec, "wall_impulse")[:, :2, 1].sum(axis=1))
            ax[0, 2].plot(rec["t_bins"][1:], w * 1e6, **style)
            t_last = float(rec["t"][-1])
            for j, t in enumerate([t for t in (0.04, 0.06, 0.08) if t <= t_last][-2:]):
                z, K, _ = ob.kinetic_profile(rec, t)
                ax[1, 0].plot(0.5 * (z[1:] + z[:-1]) * 1e3, K, ls=("-", "--")[j], **style)
                if t + 5e-3 <= t_last + 1e-12:
                    zp, pp = ob.pressure_profile(rec, t, window=5e-3, scene=scene)
                    ax[1, 1].semilogy(0.5 * (zp[1:] + zp[:-1]) * 1e3, np.where(pp > 0, pp, np.nan),
                                      ls=("-", "--")[j], **style)
            nc = ob.momentum_transfer_rate(rec, scene).mean(axis=1)
            ax[1, 2].semilogy(rec["t_bins"][1:], np.where(nc > 0, nc, np.nan), **style)
    t0 = runs[0]["ed"]["t"]
    ax[0, 1].plot(t0, -9.81 * t0, "k:", lw=1, label="-g t")
    titles = ["centre-of-mass height (mm)", "mean v_z (m/s)", "side-wall impulse on the pile (µN s)",
              "K(z) (m²/s²), late times solid/dashed", "pp(z) over 5 ms (kg m/s)",
              "mean momentum transfer (particle weights)"]
    for a, title in zip(ax.flat, titles):
        a.set_title(title, fontsize=9)
    for a in ax[0]:
        a.set_xlabel("t (s)")
    ax[1, 0].set_xlabel("z (mm)")
    ax[1, 1].set_xlabel("z (mm)")
    ax[1, 2].set_xlabel("t (s)")
    ax[0, 1].legend(fontsize=7)
    fig.suptitle(f"CD (blue) and ED (red), preset ({preset})", fontsize=10)
    return fig

"""The crack map: over a grid of wall friction mu_w and restitution eps, how likely the
paper's falling pile is to open a crack across the channel, when the first one opens,
and how strongly the walls brake the pile.  ``jaxgran crackmap`` runs it.

For each (mu_w, eps) the pile is run from ``seeds`` relaxed initial states
(``jaxgran.scenes.falling_pile(preset, seed=k)``); eps sets the particle and the
wall restitution together (``jaxgran.grid``'s rule: ``eps_wall`` follows ``eps``);
mu, beta0 and beta0_w keep the preset's values.  Per cell:

  p_crack     fraction of seeds with a crack (``jaxgran.cracks.first_crack`` at
              every output time) before ``t_end`` (the paper's 0.08 s)
  t_crack     mean time of the first crack over the seeds that crack, s (NaN: none)
  decel       mean deceleration of the pile by the walls, m/s^2: g + a, with a the
              centre of mass's vertical acceleration from a least-squares parabola
              through its height over [0, t_end] (0: free fall, g: held still)
"""

from __future__ import annotations

import csv
import io as _stdio
import os

import numpy as np

from . import scenes
from .accuracy import REFERENCE_TC
from .io import atomic_savefig, atomic_write
from .sweeps import grid, seed_states, sweep

__all__ = ["crackmap", "summarise", "plot", "MU_WALL", "EPS", "T_CRACK"]

MU_WALL = (0.0, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
EPS = (0.8, 0.85, 0.9, 0.95, 0.98)
T_CRACK = 0.08
"""s: the horizon of the crack probability (the paper's pile is followed to about 0.08 s)."""

COLUMNS = ("mu_wall", "eps", "n_seeds", "p_crack", "t_crack_mean_s", "t_crack_min_s", "decel_m_s2",
           "decel_over_g")


def _deceleration(t, z, g):
    """g + the vertical acceleration of a least-squares parabola z(t), m/s^2."""
    c2 = np.polyfit(np.asarray(t, float), np.asarray(z, float), 2)[0]
    return g + 2.0 * c2


def summarise(res, scene, t_end: float = T_CRACK) -> list:
    """Rows (dicts with ``COLUMNS``) per (mu_wall, eps) of a sweep that observed
    "com" and "first_crack" with coordinates mu_wall, eps and seed."""
    g = float(np.hypot(*scene.gravity))
    t = np.asarray(res.t)
    rows = []
    mus = sorted(set(np.asarray(res.coords["mu_wall"]).tolist()))
    epss = sorted(set(np.asarray(res.coords["eps"]).tolist()))
    for mu in mus:
        for eps in epss:
            m = res.mask(mu_wall=mu, eps=eps)
            tc = np.asarray(res.observed["first_crack"])[m]
            cracked = np.isfinite(tc) & (tc <= t_end * (1 + 1e-9))
            dec = [_deceleration(t, z[:, 1], g) for z in np.asarray(res.observed["com"])[m]]
            rows.append({"mu_wall": mu, "eps": eps, "n_seeds": int(m.sum()), "p_crack": float(cracked.mean()),
                         "t_crack_mean_s": float(tc[cracked].mean()) if cracked.any() else float("nan"),
                         "t_crack_min_s": float(tc[cracked].min()) if cracked.any() else float("nan"),
                         "decel_m_s2": float(np.mean(dec)), "decel_over_g": float(np.mean(dec) / g)})
    return rows


def _table(rows, key):
    mus = sorted({r["mu_wall"] for r in rows})
    epss = sorted({r["eps"] for r in rows})
    a = np.full((len(epss), len(mus)), np.nan)
    for r in rows:
        a[epss.index(r["eps"]), mus.index(r["mu_wall"])] = r[key]
    return mus, epss, a


def plot(rows, title: str = ""):
    """Three heat maps over (mu_w, eps): crack probability, first-crack time (ms), deceleration / g."""
    from matplotlib.figure import Figure   # no pyplot: no backend, no global figure list
    panels = (("p_crack", "P(crack before %.0f ms)" % (T_CRACK * 1e3), 1.0, "{:.2f}"),
              ("t_crack_mean_s", "first crack, mean time (ms)", 1e3, "{:.0f}"),
              ("decel_over_g", "mean deceleration / g", 1.0, "{:.2f}"))
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, (key, label, scale, fmt) in zip(axes, panels):
        mus, epss, a = _table(rows, key)
        a = a * scale
        im = ax.imshow(a, origin="lower", aspect="auto", cmap="viridis",
                       vmin=0 if key == "p_crack" else None, vmax=1 if key == "p_crack" else None)
        ax.set_xticks(range(len(mus)), [f"{m:g}" for m in mus])
        ax.set_yticks(range(len(epss)), [f"{e:g}" for e in epss])
        ax.set_xlabel(r"wall friction $\mu_w$")
        ax.set_ylabel(r"restitution $\varepsilon = \varepsilon_w$")
        ax.set_title(label)
        for i in range(a.shape[0]):
            for j in range(a.shape[1]):
                ax.text(j, i, "-" if not np.isfinite(a[i, j]) else fmt.format(a[i, j]), ha="center",
                        va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax)
    if title:
        fig.suptitle(title)
    return fig


def _csv_text(rows):
    buf = _stdio.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in COLUMNS})
    return buf.getvalue()


def crackmap(preset: str = "a", mu_wall=MU_WALL, eps=EPS, seeds: int = 8, engine: str = "ed", out: str = ".",
             *, n: int = scenes.PAPER_N, t_end: float = T_CRACK, every: float = 1e-3, dt: float | None = None,
             sweeps: int | None = None, tc: float = REFERENCE_TC, relaxed: bool = True, progress=None, executor=None) -> dict:
    """Run the crack map and write ``out/crackmap-<preset>-<engine>.{png,csv,npz}``
    atomically (the npz is the ``SweepResult``).  Returns {"rows", "paths", "result"}.

    engine "ed": ``jaxgran.ed.sweep`` (a process pool, or ``executor``) with TC model ``tc``
    (default: ED converged in tc, ``accuracy.REFERENCE_TC``; ED's own 1e-5 s moves the braking at
    mu_w = 0.5, eps = 0.8 from 0.31 g to 0.08 g: docs/sweeps.md);
    "cd": ``jaxgran.sweep`` with ``Solver.preset("paper", dt=dt, sweeps=sweeps)`` (None:
    the preset's).  ``relaxed=False``: the
    unrelaxed lattices (quick tests only; the paper relaxes its pile).
    """
    if engine not in ("cd", "ed"):
        raise ValueError(f"engine must be 'cd' or 'ed', got {engine!r}")
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be an int >= 1, got {seeds!r}")
    scene, params, _ = scenes.falling_pile(preset, n=n, relaxed=False)
    params_grid = grid(base=params, mu_wall=list(mu_wall), eps=list(eps))
    seed_list = list(range(int(seeds)))
    states = seed_states(seed_list, preset, n=n, relaxed=relaxed)
    observe = ("com", "first_crack")
    if engine == "ed":
        from .ed import sweep as ed_sweep
        res = ed_sweep(scene, params_grid, states, t_end, seeds=seed_list, observe=observe, every=every,
                       progress=progress, executor=executor, tc=tc)
        model = f"ED, tc {tc:g} s"
    else:
        from ._types import Solver
        solver = Solver.preset("paper", **{k: v for k, v in (("dt", dt), ("sweeps", sweeps)) if v is not None})
        res = sweep(scene, params_grid, states, solver, t_end, seeds=seed_list,
                    observe=observe, every=every, progress=progress)
        model = f"CD, dt {solver.dt:g} s, {solver.sweeps} sweeps"
    rows = summarise(res, scene, t_end)
    stem = os.path.join(out, f"crackmap-{preset}-{engine}")
    with atomic_write(stem + ".csv", "w") as f:
        f.write(_csv_text(rows))
    fig = plot(rows, f"preset ({preset}), {model}, {n} spheres, {len(seed_list)} seeds, 0-{t_end * 1e3:g} ms")
    atomic_savefig(fig, stem + ".png", dpi=110)
    res.to_npz(stem + ".npz")
    return {"rows": rows, "paths": [stem + ".png", stem + ".csv", stem + ".npz"], "result": res}

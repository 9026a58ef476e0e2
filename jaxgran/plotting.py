"""Figures of runs: snapshots of the particles, energies, centre-of-mass height.

The numbers come from ``jaxgran.observables`` (``energies`` is re-exported here).

Pure matplotlib object API (``matplotlib.figure.Figure``), never ``pyplot``:
safe under the Agg backend, in scripts, tests and servers; nothing is shown.
matplotlib is imported lazily, so ``import jaxgran`` does not need it.
Each function draws into ``ax`` if given, else into a new ``Figure``, and
returns the axes (its figure is ``ax.figure``; save it with
``jaxgran.io.atomic_savefig``).

``records`` is the dict returned by ``jaxgran.simulate`` (or ``io.load_run``)
with ``"states"`` recorded: ``x`` (K+1, N, 2), ``v``, ``omega`` and ``t``.

Movies (``animate``: MP4, GIF, or inline HTML in a notebook) and the force
network (``force_chains``) live in ``_movie.py`` and ``_chains.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import observables
from ._chains import chain_segments, force_chains
from ._movie import animate, ffmpeg_path
from .observables import energies
from .records import need

__all__ = ["new_axes", "plot_snapshots", "plot_energy", "plot_com_height", "energies",
           "snapshot_indices", "snapshot_offsets",
           "SnapshotLayout", "animate", "ffmpeg_path", "force_chains", "chain_segments", "show", "in_notebook"]


def new_axes(figsize=(6.0, 4.0), ncols: int = 1, **subplot_kw):
    """A new ``Figure`` (no pyplot) and its axes (one, or an array for ncols > 1)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(1, ncols, subplot_kw=subplot_kw or None)
    return axes


def in_notebook() -> bool:
    """True inside a Jupyter kernel (where figures can be shown inline)."""
    import sys

    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def show(fig_or_ax, name: str, out: str | None = None, dpi: int = 100):
    """Show a figure inline in a notebook, or write it to a file outside one.

    In a Jupyter kernel the figure is displayed; it is also written when
    ``out`` or ``$JAXGRAN_OUT`` names a directory.  Elsewhere (a script, the
    tests) it is written to ``out``, else ``$JAXGRAN_OUT``, else the current
    directory, as ``<name>.png`` (atomically).  Returns the path written or None.
    """
    import os

    from .io import atomic_savefig

    if isinstance(fig_or_ax, np.ndarray):   # the axes of new_axes(ncols=...)
        fig_or_ax = fig_or_ax.flat[0]
    fig = getattr(fig_or_ax, "figure", fig_or_ax)
    if not isinstance(name, str) or not name or os.sep in name:
        raise ValueError(f"name must be a file name stem without a directory, got {name!r}")
    notebook = in_notebook()
    if notebook:
        import io as _bytes

        from IPython.display import Image, display
        # as PNG bytes: a pyplot-free Figure has no inline formatter of its own
        buf = _bytes.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        display(Image(data=buf.getvalue(), format="png"))
    out = out or os.environ.get("JAXGRAN_OUT") or (None if notebook else ".")
    if out is None:
        return None
    return atomic_savefig(fig, os.path.join(out, name + ".png"), dpi=dpi)


def snapshot_indices(records, times) -> list[int]:
    """Indices of the recorded frames nearest to ``times`` (s)."""
    t = need(records, "t")
    return [int(np.argmin(np.abs(t - float(s)))) for s in np.atleast_1d(times)]


class SnapshotLayout(NamedTuple):
    """Where ``plot_snapshots`` draws each frame (lengths in m)."""

    frames: list      # the recorded frame nearest to each time
    shifts: np.ndarray  # (F,): frame j is drawn shifted right by j (box width + gap)
    left: float       # the box's side walls, or the particles' extent where one is absent
    right: float
    gap: float        # between frames; default 0.3 box widths


def snapshot_offsets(records, scene, times, gap: float | None = None) -> SnapshotLayout:
    """The layout of ``plot_snapshots(records, scene, times, gap=gap)``: draw
    over frame j at x + shifts[j]."""
    x = need(records, "x")
    r = np.asarray(scene.radius, float)
    frames = snapshot_indices(records, times)
    walls = scene.walls
    left = walls.left if walls.left is not None else float(np.nanmin(x[frames][..., 0] - r))
    right = walls.right if walls.right is not None else float(np.nanmax(x[frames][..., 0] + r))
    width = right - left
    gap = 0.3 * width if gap is None else gap
    return SnapshotLayout(frames, np.arange(len(frames)) * (width + gap), left, right, gap)


def plot_snapshots(records, scene, times, ax=None, color_by=None, *, highlight=(), gap: float | None = None,
                   cmap: str | None = None, vmin=None, vmax=None, colorbar: bool = True, label_times: bool = True):
    """Snapshots of the particles at ``times`` (s), side by side, with the walls.

    Disks are drawn to scale as circles; frame j is shifted right by
    j (box width + ``gap``).  The nearest recorded frame to each time is used.

    color_by: None (one colour); ``"impacts"`` (impacts per particle per ms in
      the recording interval before each frame, ``observables.collision_rate``;
      greyscale black = 0 to white >= 10, like the paper's Fig. 1b; 0 at the
      first frame; needs ``"impacts"`` recorded);
      ``"spin"`` (black clockwise, white counter-clockwise, the paper's Fig. 7a);
      ``"speed"`` (|v|); or an array of values, (N,) for all frames or
      (K+1, N) per recorded frame.
    highlight: particle indices drawn red and circled in red, three diameters
      wide, so that one sphere stands out in a pile (e.g. ``scenes.paper_index(371)``).
    label_times: each frame's time as a label below it (outside the axes, so it
      never covers a particle).
    """
    from matplotlib.collections import EllipseCollection

    x = need(records, "x")
    t = need(records, "t")
    r = np.asarray(scene.radius, float)
    frames, shifts, left, right, gap = snapshot_offsets(records, scene, times, gap)
    if ax is None:
        ax = new_axes(figsize=(1.6 * len(frames) + 1.5, 6.0))
    values, default_cmap, lims, label = colour_values(records, color_by, x.shape[1])
    cmap = cmap or default_cmap
    vmin = lims[0] if vmin is None else vmin
    vmax = lims[1] if vmax is None else vmax
    walls = scene.walls
    width = right - left
    ylo = np.nanmin(x[frames][..., 1] - r[None])
    yhi = np.nanmax(x[frames][..., 1] + r[None])
    if walls.bottom is not None:
        ylo = min(ylo, walls.bottom)
    if walls.top is not None:
        yhi = max(yhi, walls.top)
    pad = 0.02 * (yhi - ylo)
    mappable = None
    for j, k in enumerate(frames):
        shift = shifts[j]
        xy = x[k] + np.array([shift, 0.0])
        kw = dict(widths=2 * r, heights=2 * r, angles=np.zeros_like(r), units="xy", offsets=xy,
                  offset_transform=ax.transData, linewidths=0.2, edgecolors="0.3")
        if values is None:
            coll = EllipseCollection(facecolors="tab:orange", **kw)
        else:
            coll = EllipseCollection(cmap=cmap, **kw)
            coll.set_array(np.asarray(values[k] if values.ndim == 2 else values, float))
            coll.set_clim(vmin, vmax)
            mappable = coll
        ax.add_collection(coll)
        if len(highlight):
            h = np.asarray(highlight, int)
            ax.add_collection(EllipseCollection(
                widths=2 * r[h], heights=2 * r[h], angles=np.zeros(len(h)), units="xy", offsets=xy[h],
                offset_transform=ax.transData, facecolors="red", edgecolors="red", linewidths=0.5))
            ax.add_collection(EllipseCollection(
                widths=6 * r[h], heights=6 * r[h], angles=np.zeros(len(h)), units="xy", offsets=xy[h],
                offset_transform=ax.transData, facecolors="none", edgecolors="red", linewidths=1.2))
        for pos in (walls.left, walls.right):
            if pos is not None:
                ax.plot([pos + shift] * 2, [ylo - pad, yhi + pad], color="k", lw=1.0)
        for pos in (walls.bottom, walls.top):
            if pos is not None:
                ax.plot([left + shift, right + shift], [pos] * 2, color="k", lw=1.0)
    ax.set_xlim(left - gap / 2, left + len(frames) * (width + gap) - gap / 2)
    ax.set_ylim(ylo - pad, yhi + pad)
    ax.set_aspect("equal")
    if label_times:
        ax.set_xticks(left + shifts + width / 2, [f"t = {t[k] * 1e3:.0f} ms" for k in frames], fontsize=8)
        ax.tick_params(axis="x", length=0)
    else:
        ax.set_xticks([])
    ax.set_ylabel("height (m)")
    if mappable is not None and colorbar:
        ax.figure.colorbar(mappable, ax=ax, label=label, shrink=0.6)
    return ax


def plot_energy(records, scene, ax=None):
    """Energies vs time: kinetic (translational and rotational), and the loss of
    total energy E(0) - E(t) (what the collisions dissipated), in J."""
    e = energies(records, scene)
    if ax is None:
        ax = new_axes()
    t_ms = e["t"] * 1e3
    ax.plot(t_ms, e["kinetic"], label="kinetic (translation)")
    ax.plot(t_ms, e["rotational"], label="kinetic (rotation)")
    ax.plot(t_ms, e["total"][0] - e["total"], label="dissipated, E(0) - E(t)", ls="--")
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("energy (J)")
    ax.legend(fontsize=8)
    return ax


def plot_com_height(records, scene, ax=None, free_fall: bool = True):
    """Centre-of-mass height vs time, with the free-fall parabola from the initial
    centre of mass and its vertical velocity for reference."""
    com = observables.centre_of_mass(records, scene)
    t, y = com["t"], com["z"]
    if ax is None:
        ax = new_axes()
    ax.plot(t * 1e3, y * 1e3, label="centre of mass")
    if free_fall:
        vy0 = float(com["v_z"][0])
        gy = scene.gravity[1]
        ax.plot(t * 1e3, (y[0] + vy0 * (t - t[0]) + 0.5 * gy * (t - t[0]) ** 2) * 1e3, ls=":", color="0.4",
                label="free fall")
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("height (mm)")
    ax.legend(fontsize=8)
    return ax


def colour_values(records, color_by, n):
    """The colouring of N = ``n`` disks by ``color_by`` (see ``plot_snapshots``):
    (values or None, cmap, (vmin, vmax), colorbar label)."""
    if color_by is None:
        return None, None, (None, None), ""
    if isinstance(color_by, str):
        if color_by == "impacts":
            rate = observables.collision_rate(records)          # frame k shows the bin ending at t[k]
            return (np.concatenate([np.zeros_like(rate[:1]), rate], axis=0), "gray", (0.0, 10.0),
                    "impacts per ms")
        if color_by == "spin":
            return observables.spin_map(records), "gray", (-1.0, 1.0), "spin (white: counter-clockwise)"
        if color_by == "speed":
            s = np.linalg.norm(need(records, "v"), axis=-1)
            return s, "viridis", (0.0, float(s.max()) or 1.0), "|v| (m/s)"
        raise ValueError(f"color_by must be None, 'impacts', 'spin', 'speed' or an array, got {color_by!r}")
    vals = np.asarray(color_by, float)
    if vals.ndim not in (1, 2) or vals.shape[-1] != n:
        raise ValueError(f"color_by array must have shape (N,) or (frames, N) with N = {n}, got {vals.shape}")
    return vals, "viridis", (float(np.nanmin(vals)), float(np.nanmax(vals))), ""

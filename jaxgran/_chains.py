"""``force_chains``: the contact network of one frame, line width proportional to the normal impulse."""

from __future__ import annotations

import numpy as np

from ._movie import draw_particles, draw_walls, frame_limits
from .records import need

__all__ = ["force_chains", "chain_segments"]


def chain_segments(scene, records, frame: int):
    """(segments (M, 2, 2) m, normal impulses (M,) kg m/s) of the contacts of
    ``frame``: a pair from i's centre to j's, a wall contact from i's centre to
    its contact point on the wall (the centre minus r_i n)."""
    from .analysis import contacts_at

    c = contacts_at(records, frame)
    x = need(records, "x").astype(float)[int(frame)]
    r = np.asarray(scene.radius, float) * np.ones(x.shape[0])
    i, j = c["contact_i"].astype(int), c["contact_j"].astype(int)
    n = c["contact_n"].astype(float).reshape(-1, 2)
    ends = np.where((j >= 0)[:, None], x[np.maximum(j, 0)], x[i] - r[i][:, None] * n)
    return np.stack([x[i], ends], axis=1), c["contact_pn"].astype(float)


def force_chains(scene, records, frame: int, ax=None, *, max_width: float = 4.0, color="k",
                 particles: bool = True, walls: bool = True):
    """Draw the force network of ``frame`` (>= 1; needs records "states" and
    "contacts"): a line per contact that carried a normal impulse in the
    interval ending at the frame, of width ``max_width`` points times P_n /
    max P_n (so width is proportional to the normal impulse, or mean normal
    force over the interval), over the disks drawn faintly to scale.

    Returns the axes; the lines are ``ax.collections[-1]`` (a LineCollection).
    """
    from matplotlib.collections import LineCollection

    from .plotting import new_axes

    seg, pn = chain_segments(scene, records, frame)
    x = need(records, "x").astype(float)
    r = np.asarray(scene.radius, float) * np.ones(x.shape[1])
    k = int(frame)
    if ax is None:
        xlim, ylim = frame_limits(scene, x[k:k + 1], r)
        aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
        ax = new_axes(figsize=(min(8.0, max(3.0, 6.0 / aspect)), min(8.0, max(3.0, 6.0 * aspect))))
    xlim, ylim = frame_limits(scene, x[k:k + 1], r)
    if particles:
        draw_particles(ax, x[k], r, facecolors="0.92", edgecolors="0.7")
    if walls:
        draw_walls(ax, scene, xlim, ylim)
    keep = pn > 0
    top = float(pn[keep].max()) if keep.any() else 1.0
    lines = LineCollection(seg[keep], linewidths=max_width * pn[keep] / top, colors=color, capstyle="round")
    ax.add_collection(lines)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    t = need(records, "t").astype(float)
    ax.set_title(f"contact impulses, {t[k - 1] * 1e3:.2f}-{t[k] * 1e3:.2f} ms (max {top:.2e} kg m/s)",
                 fontsize=9)
    return ax

"""Cracks across a pile: where the particles' contact graph splits into large pieces.

Pure NumPy over a run's records (``record="states"``; positions only), for
either engine.  The paper's falling pile opens such cracks as it falls.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .neighbours import close_pairs
from .records import frame_index, need

__all__ = ["Crack", "cracks", "first_crack"]


class Crack(NamedTuple):
    """A crack across the pile at one output time (lengths in m).

    t: output time, s; z: height of the opening, midway between
    ``z_low_top`` (the highest top surface, y + r, of the piece below) and
    ``z_high_bottom`` (the lowest bottom surface, y - r, of the piece above);
    for an inclined crack z_low_top may exceed z_high_bottom.  opening: the
    smallest surface distance between a particle below and one above.
    n_below, n_above: the particles in the two large pieces it separates.
    """

    t: float
    z: float
    z_low_top: float
    z_high_bottom: float
    opening: float
    n_below: int
    n_above: int


def _components(n, i, j):
    """Connected-component labels (N,) by min-label propagation with pointer jumping."""
    lab = np.arange(n)
    while True:
        m = np.minimum(lab[i], lab[j])
        new = lab.copy()
        np.minimum.at(new, i, m)
        np.minimum.at(new, j, m)
        new = new[new]            # labels are node ids whose own label is no larger
        if np.array_equal(new, lab):
            return lab
        lab = new


def _min_gap(xa, ra, xb, rb, chunk=512):
    best = np.inf
    for s in range(0, len(xa), chunk):
        dist = np.linalg.norm(xa[s:s + chunk, None, :] - xb[None, :, :], axis=-1)
        best = min(best, float(np.min(dist - ra[s:s + chunk, None] - rb[None, :])))
    return best


def _default_min_size(scene, x, d):
    w = scene.walls
    if w.left is not None and w.right is not None:
        width = float(w.right) - float(w.left)
    else:
        width = float(np.nanmax(x[..., 0]) - np.nanmin(x[..., 0])) + d
    return max(2, int(width // d))


def _cracks_at(t, x, r, d, gap, min_size):
    ok = np.all(np.isfinite(x), axis=1)
    idx = np.flatnonzero(ok)
    xs, rs = x[idx], r[idx]
    i, j = close_pairs(xs, rs, gap * d)
    lab = _components(len(idx), i, j)
    sizes = np.bincount(lab, minlength=len(idx))
    big = np.flatnonzero(sizes >= min_size)
    if len(big) < 2:
        return []
    heights = np.array([xs[lab == b, 1].mean() for b in big])
    big = big[np.argsort(heights)]
    out = []
    for lo, hi in zip(big[:-1], big[1:]):
        a, b = lab == lo, lab == hi
        top = float(np.max(xs[a, 1] + rs[a]))
        bottom = float(np.min(xs[b, 1] - rs[b]))
        out.append(Crack(t=float(t), z=0.5 * (top + bottom), z_low_top=top, z_high_bottom=bottom,
                         opening=_min_gap(xs[a], rs[a], xs[b], rs[b]), n_below=int(a.sum()),
                         n_above=int(b.sum())))
    return out


def cracks(records, scene, t=None, gap: float = 0.1, min_size: int | None = None) -> list:
    """Cracks that split the pile, at the output time ``t`` (None: every output time).

    Definition: link two particles when their surface gap is below
    ``gap`` d (d = 2 max radius; walls are not linked).  The pile has a crack
    when this graph has two or more *large* connected pieces, each of at least
    ``min_size`` particles (default: one full row of the channel,
    floor(width / d), width from the side walls); smaller clusters -- the
    fluidised top, loose particles -- are ignored.  The large pieces are
    ordered by their mean centre height and each boundary between consecutive
    ones is one ``Crack`` (see its fields).  Returns a list of ``Crack``
    ordered by time, then height.  Needs record "states" (positions only).
    """
    x_all = need(records, "x").astype(float)
    tt = need(records, "t").astype(float)
    r = np.asarray(scene.radius, float)
    if r.shape != (x_all.shape[1],):
        raise ValueError(f"scene has {r.shape[0] if r.ndim else 0} particles but the records have "
                         f"{x_all.shape[1]}")
    if not (isinstance(gap, (int, float, np.integer, np.floating)) and gap > 0):
        raise ValueError(f"gap must be > 0 (a fraction of the diameter), got {gap!r}")
    d = 2 * float(r.max())
    if min_size is None:
        min_size = _default_min_size(scene, x_all, d)
    elif isinstance(min_size, bool) or not isinstance(min_size, (int, np.integer)) or min_size < 1:
        raise ValueError(f"min_size must be an int >= 1, got {min_size!r}")
    frames = range(len(tt)) if t is None else [frame_index(records, t)]
    out = []
    for k in frames:
        out.extend(_cracks_at(tt[k], x_all[k], r, d, gap, int(min_size)))
    return out


def first_crack(records, scene, **kw):
    """The earliest crack (the lowest, if several open at once), or None;
    keyword arguments as for ``cracks`` (t excepted)."""
    if "t" in kw:
        raise TypeError("first_crack scans every output time: do not pass t")
    found = cracks(records, scene, **kw)
    return found[0] if found else None

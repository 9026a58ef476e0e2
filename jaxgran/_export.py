"""Runs as files for the standard viewers: ParaView (VTP + PVD) and OVITO (extended XYZ).

Plain-text formats written with the standard library, each file atomically
(``io.atomic_write``).  The plane of the run is z = 0.
"""

from __future__ import annotations

import os
from xml.sax.saxutils import quoteattr

import numpy as np

from ._run import CONTACT_KEYS
from .records import need

__all__ = ["export_vtk", "export_xyz"]


def atomic_write(path, mode="w"):
    """``io.atomic_write``, imported at call time: ``io`` imports this module at its end."""
    from . import io
    return io.atomic_write(path, mode)


def _fmt(a) -> str:
    a = np.asarray(a)
    if a.dtype.kind in "iub":
        return " ".join(str(int(v)) for v in a.ravel())
    return " ".join(repr(float(v)) for v in a.ravel())   # repr: round trips float64 exactly


def _check(scene, records):
    if not isinstance(records, dict):
        raise TypeError(f"records must be a dict (as returned by simulate), got {type(records).__name__}")
    x = need(records, "x")
    n = int(np.shape(scene.radius)[0])
    if x.ndim != 3 or x.shape[1] != n:
        raise ValueError(f"records['x'] must have shape (frames, N = {n}, 2) for this scene, got {x.shape}")
    return x.astype(float), need(records, "v").astype(float), need(records, "omega").astype(float), \
        need(records, "t").astype(float), np.asarray(scene.radius, float) * np.ones(n)


def _xyz3(a2):
    return np.concatenate([a2, np.zeros(a2.shape[:-1] + (1,))], axis=-1)


def _array(name, a, ncomp=1):
    kind = "Int32" if np.asarray(a).dtype.kind in "iub" else "Float64"
    return (f'<DataArray type="{kind}" Name="{name}" NumberOfComponents="{ncomp}" format="ascii">'
            f"{_fmt(a)}</DataArray>")


def _polydata(points, point_arrays=(), lines=None, cell_arrays=()):
    n_pts = len(points)
    n_lines = 0 if lines is None else len(lines)
    verts = "" if n_lines else (
        f'<Verts>{_array("connectivity", np.arange(n_pts, dtype=np.int32))}'
        f'{_array("offsets", np.arange(1, n_pts + 1, dtype=np.int32))}</Verts>')
    line_xml = "" if not n_lines else (
        f'<Lines>{_array("connectivity", np.asarray(lines, np.int32).ravel())}'
        f'{_array("offsets", 2 * np.arange(1, n_lines + 1, dtype=np.int32))}</Lines>')
    pd = "".join(_array(name, a, c) for name, a, c in point_arrays)
    cd = "".join(_array(name, a, c) for name, a, c in cell_arrays)
    n_verts = 0 if n_lines else n_pts
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian">\n<PolyData>\n'
            f'<Piece NumberOfPoints="{n_pts}" NumberOfVerts="{n_verts}" NumberOfLines="{n_lines}" '
            'NumberOfStrips="0" NumberOfPolys="0">\n'
            f'<Points>{_array("Points", _xyz3(np.asarray(points, float).reshape(-1, 2)), 3)}</Points>\n'
            f"<PointData>{pd}</PointData>\n<CellData>{cd}</CellData>\n{verts}{line_xml}\n"
            "</Piece>\n</PolyData>\n</VTKFile>\n")


def _pvd(entries):
    rows = "\n".join(f'<DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>' for t, f in entries)
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0" byte_order="LittleEndian">\n'
            f"<Collection>\n{rows}\n</Collection>\n</VTKFile>\n")


def _write_text(path, text):
    with atomic_write(path, "w") as f:
        f.write(text)
    return path


def _prefix(prefix):
    if not isinstance(prefix, (str, os.PathLike)):
        raise TypeError(f"prefix must be a path (str or os.PathLike), got {type(prefix).__name__}")
    prefix = os.fspath(prefix)
    if not os.path.basename(prefix):
        raise ValueError(f"prefix must end in a file name stem (e.g. 'out/run'), got {prefix!r}")
    return prefix


def export_vtk(prefix, scene, records) -> list:
    """Write the run for ParaView: ``{prefix}_{k:05d}.vtp`` per frame k and
    ``{prefix}.pvd`` indexing them with their times (open the .pvd).

    Each VTP holds one vertex per particle at (x, y, 0), m, with point data
    ``radius`` (m; not the diameter: scale glyphs by it with factor 2 for
    spheres of the right size), ``velocity`` (m/s, 3 components, z = 0),
    ``spin`` (omega about +z, rad/s, counter-clockwise positive), ``id`` and,
    if recorded, ``impacts`` (collisions in the interval ending at the frame; 0
    at frame 0).  When the records hold contacts (record ``"contacts"``),
    ``{prefix}_contacts_{k:05d}.vtp`` and ``{prefix}_contacts.pvd`` hold the
    contact network: a line cell per contact from particle i's centre to j's
    centre (or to the contact point on the wall), with cell data
    ``normal_impulse`` and ``tangential_impulse`` (kg m/s, on i over the
    interval, tangent (-n_y, n_x)), ``normal`` (from j into i), ``i`` and ``j``
    (a wall: -1 left, -2 right, -3 bottom, -4 top).

    Every file is written atomically; the directory is created if missing.
    Returns the paths written, the .pvd files first.
    """
    prefix = _prefix(prefix)
    x, v, w, t, r = _check(scene, records)
    n_frames = len(t)
    impacts = records.get("impacts")
    if impacts is not None:
        impacts = np.concatenate([np.zeros((1, x.shape[1]), np.int64), np.asarray(impacts, np.int64)])
    has_contacts = all(k in records for k in CONTACT_KEYS)
    base, stem = os.path.dirname(prefix), os.path.basename(prefix)
    frames, contact_frames, written = [], [], []
    ids = np.arange(x.shape[1], dtype=np.int32)
    for k in range(n_frames):
        arrays = [("radius", r, 1), ("velocity", _xyz3(v[k]), 3), ("spin", w[k], 1), ("id", ids, 1)]
        if impacts is not None:
            arrays.append(("impacts", impacts[k].astype(np.int32), 1))
        name = f"{stem}_{k:05d}.vtp"
        written.append(_write_text(os.path.join(base, name), _polydata(x[k], arrays)))
        frames.append((float(t[k]), name))
        if has_contacts:
            name = f"{stem}_contacts_{k:05d}.vtp"
            written.append(_write_text(os.path.join(base, name), _contact_polydata(records, x[k], r, k)))
            contact_frames.append((float(t[k]), name))
    pvds = [_write_text(prefix + ".pvd", _pvd(frames))]
    if has_contacts:
        pvds.append(_write_text(prefix + "_contacts.pvd", _pvd(contact_frames)))
    return pvds + written


def _contact_polydata(records, xk, r, k):
    sel = np.asarray(records["contact_frame"]) == k
    i = np.asarray(records["contact_i"])[sel].astype(int)
    j = np.asarray(records["contact_j"])[sel].astype(int)
    n = np.asarray(records["contact_n"], float)[sel].reshape(-1, 2)
    pn = np.asarray(records["contact_pn"], float)[sel]
    pt = np.asarray(records["contact_pt"], float)[sel]
    ends = np.where((j >= 0)[:, None], xk[np.maximum(j, 0)], xk[i] - r[i][:, None] * n)
    points = np.concatenate([xk[i], ends]) if len(i) else np.zeros((0, 2))
    m = len(i)
    lines = np.stack([np.arange(m), m + np.arange(m)], axis=1)
    cells = [("normal_impulse", pn, 1), ("tangential_impulse", pt, 1), ("normal", _xyz3(n), 3),
             ("i", i.astype(np.int32), 1), ("j", j.astype(np.int32), 1)]
    return _polydata(points, lines=lines if m else None, cell_arrays=cells if m else ())


def export_xyz(path, scene, records) -> str:
    """Write the run for OVITO as one extended-XYZ file, a frame per output time.

    Each frame: the particle count, then a comment line ``Properties=species:S:1:
    pos:R:3:radius:R:1:velo:R:3:omega:R:3 Time=<t in s> pbc="F F F"``, then a
    line per particle: species (``S<k>``, k the index of its radius among the
    scene's distinct radii, smallest first), position (x, y, 0) m, radius m,
    velocity (vx, vy, 0) m/s, angular velocity (0, 0, omega) rad/s.  Written
    atomically; returns the path.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    x, v, w, t, r = _check(scene, records)
    species = np.unique(r, return_inverse=True)[1].reshape(-1)
    header = 'Properties=species:S:1:pos:R:3:radius:R:1:velo:R:3:omega:R:3 Time={t!r} pbc="F F F"'
    with atomic_write(path, "w") as f:
        for k in range(len(t)):
            f.write(f"{x.shape[1]}\n{header.format(t=float(t[k]))}\n")
            rows = zip(species.tolist(), x[k].tolist(), r.tolist(), v[k].tolist(), w[k].tolist())
            for s, (px, py), rad, (vx, vy), om in rows:   # Python floats: repr round-trips exactly
                f.write(f"S{s} {px!r} {py!r} 0.0 {rad!r} {vx!r} {vy!r} 0.0 0.0 0.0 {om!r}\n")
    return os.fspath(path)

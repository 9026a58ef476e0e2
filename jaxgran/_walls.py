"""Wall geometry, defined once: names, order, inward normals.

Walls are flat and axis-aligned.  Every array over walls (the records'
``wall_impulse`` (K, 4, 2), the ED engine's wall codes -1 - index, the CD
solver's wall slots of present walls) follows the order of ``WALL_NAMES``.
"""

from __future__ import annotations

__all__ = ["WALL_NAMES", "WALL_NORMALS", "WALL_AXES"]

WALL_NAMES = ("left", "right", "bottom", "top")

WALL_NORMALS = {"left": (1.0, 0.0), "right": (-1.0, 0.0), "bottom": (0.0, 1.0), "top": (0.0, -1.0)}
"""Inward unit normals, from the wall into the domain (and into a particle touching it)."""

WALL_AXES = {name: (0 if nx else 1, int(nx + ny)) for name, (nx, ny) in WALL_NORMALS.items()}
"""(axis, sign) of each wall: a centre x lies inside when sign * (x[axis] - position) >= 0."""

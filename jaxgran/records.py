"""Access to a run's records: the arrays an observable needs, and output-time lookup.

``records`` is the dict that ``jaxgran.simulate`` and ``jaxgran.ed.simulate``
return (layout: ``jaxgran._run``) or ``jaxgran.io.load_run`` reads back.  A
missing entry raises ``MissingRecordError`` naming the ``record=`` entry that
writes it.  Times must be output times: one within ``TIME_TOL`` of an output
interval of one is taken as that time; any other raises ValueError naming the
nearest (no silent interpolation).
"""

from __future__ import annotations

import math

import numpy as np

from ._run import RECORD_OF, TIME_TOL

__all__ = ["MissingRecordError", "need", "frame_index", "time_index", "bin_widths", "TIME_TOL"]


class MissingRecordError(ValueError, KeyError):
    """A record an observable needs is not in the records dict."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def need(records, key) -> np.ndarray:
    """``records[key]`` as an array; MissingRecordError names the ``record=`` entry to pass."""
    if not isinstance(records, dict):
        raise TypeError(f"records must be a dict (as returned by simulate), got {type(records).__name__}")
    if key not in records:
        entry = RECORD_OF.get(key)
        how = (f'record "{entry}": pass record=(..., "{entry}") to jaxgran.simulate or jaxgran.ed.simulate'
               if entry else "it is written by every run")
        raise MissingRecordError(f"records has no {key!r} ({how}); it has {sorted(records)}")
    return np.asarray(records[key])


def bin_widths(records) -> np.ndarray:
    """Widths of the K bins, s."""
    return np.diff(need(records, "t_bins").astype(float))


def frame_index(records, t, what: str = "t") -> int:
    """Index k of the output time ``t`` (s) in ``records['t']`` (see the module docstring)."""
    return time_index(need(records, "t").astype(float), t, what)


def time_index(grid, t, what: str = "t") -> int:
    """Index k of the time ``t`` (s) in the increasing times ``grid``: ``t`` must lie
    within ``TIME_TOL`` of the grid's smallest spacing of ``grid[k]``; ``what`` names
    ``t`` in the ValueError."""
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(t)):
        raise ValueError(f"{what} must be a finite time in s, got {t!r}")
    t = float(t)
    grid = np.asarray(grid, float)
    if grid.size == 0:
        raise ValueError(f"{what} = {t!r} s: the records hold no output times")
    k = int(np.argmin(np.abs(grid - t)))
    spacing = float(np.min(np.diff(grid))) if grid.size > 1 else 1.0
    if abs(grid[k] - t) > TIME_TOL * spacing:
        near = grid[max(k - 1, 0):k + 2]
        raise ValueError(f"{what} = {t!r} s is not an output time of the records; the nearest are "
                         f"{', '.join(f'{s:.6g}' for s in near)} s (output times run from {grid[0]:.6g} to "
                         f"{grid[-1]:.6g} s)")
    return k

"""Time-step guidance: one ``AccuracyWarning`` per run, with the fix."""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["AccuracyWarning", "OVERLAP_WARN", "warn_if_inaccurate"]

OVERLAP_WARN = 0.05
"""Largest overlap, as a fraction of the smallest diameter, that a run may reach
before ``simulate`` warns."""


class AccuracyWarning(UserWarning):
    """A run finished, but its time step was too coarse for the scene."""


def warn_if_inaccurate(info: dict, radius, dt: float, stacklevel: int = 3) -> None:
    """Warn once when ``simulate``'s ``info`` shows overlaps above ``OVERLAP_WARN``
    of the smallest diameter, sub-steps or buffer regrowths."""
    d = 2.0 * float(np.min(np.asarray(radius, float)))
    why = []
    if info["max_overlap"] > OVERLAP_WARN * d:
        why.append(f"the largest overlap reached {info['max_overlap'] / d:.3g} d "
                   f"(above {OVERLAP_WARN:g} d, d = {d:.3g} m the smallest diameter)")
    if info.get("max_substeps", 1) > 1:
        why.append(f"particles fast enough to outrun the neighbour skin needed {info['max_substeps']} "
                   "sub-steps per step")
    if info.get("regrowths", 0):
        why.append(f"the contact buffers overflowed and were regrown {info['regrowths']} time(s)")
    if why:
        warnings.warn(
            f"dt = {dt:g} s is coarse for this scene: {'; '.join(why)}. Fix: reduce Solver.dt "
            f"(try dt = {dt / 4:g} s) or, for tall piles, Solver(accelerate=True) or more sweeps; "
            "docs/stability.md lists the settings each hard case needs and "
            "benchmarks/bench_accuracy.py what accuracy costs. Silence with "
            "warnings.simplefilter('ignore', jaxgran.AccuracyWarning).",
            AccuracyWarning, stacklevel=stacklevel)

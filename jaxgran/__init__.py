"""jaxgran: contact dynamics in JAX, and an event-driven reference engine, for dense
2D granular flow of hard spheres (Luding, Duran, Clement, Rajchenbach 1996).

Precision: float32 by default; float64 when the user enables ``jax_enable_x64``
(jaxgran never sets the flag and never casts to a fixed precision).
"""

from ._contacts import (ContactCache, OVERFLOW_CELL, OVERFLOW_COLORS, OVERFLOW_DOMAIN,
                        OVERFLOW_NEIGHBORS, OVERFLOW_SKIN, Overflow, describe_overflow)
from ._accuracy import OVERLAP_WARN, AccuracyWarning
from ._law import collision
from ._run import CD_RECORDABLE as RECORDABLE   # what jaxgran.simulate records (= jaxgran.ed.RECORDS)
from ._rollout import rollout
from ._simulate import ContactOverflowError, simulate
from ._step import friction_on, init_contacts, step
from ._types import Params, Scene, Solver, State, Walls
from ._validate import check
from .sweeps import SweepResult, grid, sweep
from ._sensitivity import GradientReport, sensitivity
from ._fit import fit
from . import losses

__all__ = [
    "collision", "Params", "Scene", "Solver", "State", "Walls",
    "grid", "sweep", "SweepResult",
    "step", "rollout", "simulate", "init_contacts", "friction_on", "check", "AccuracyWarning", "OVERLAP_WARN",
    "ContactCache", "ContactOverflowError", "RECORDABLE", "Overflow", "describe_overflow",
    "OVERFLOW_CELL", "OVERFLOW_NEIGHBORS", "OVERFLOW_COLORS", "OVERFLOW_SKIN", "OVERFLOW_DOMAIN",
    "sensitivity", "GradientReport", "fit", "losses",
]
__version__ = "0.1.0"

"""The benchmarks' problems: the paper's scene and a hexagonal column (``jaxgran.accuracy.column``).

The paper's scene (Luding et al. 1996) comes from ``jaxgran.scenes.falling_pile``: glass
spheres of d = 1 mm in a channel of width L = 20.2 d, started on a triangular lattice of
constant a = d (1 + 0.01) (rows of 20 and 19 spheres) with random velocities of rms
0.05 m/s, preset (b) parameters (eps = eps_w = 0.9, mu = mu_w = 0.5, beta0 = 0.2).
"""

from __future__ import annotations

import math

from jaxgran.accuracy import column   # the static column lives with the accuracy grid (one copy)
from jaxgran.scenes import PAPER_N, falling_pile

__all__ = ["D", "MASS", "paper_scene", "column"]

D = 1e-3                                     # sphere diameter, m
MASS = 2500.0 * 4 / 3 * math.pi * (D / 2) ** 3  # glass sphere, kg


def paper_scene(n=PAPER_N, v_rms=0.05, delta=0.01, bottom=True, seed=0, **overrides):
    """(scene, params, state): the paper's pile, preset (b), via ``jaxgran.scenes.falling_pile``:
    n spheres (same 20.2 d channel, more or fewer rows), lattice constant d (1 + delta),
    seeded velocities of rms ``v_rms``, a floor at y = 0 if ``bottom``."""
    return falling_pile("b", n=n, seed=seed, delta=delta, v_rms=v_rms, bottom=bottom, relaxed=False,
                        **overrides)

"""What a run records, per step and per recording interval.

Only requested observables are computed: each is behind a Python ``if`` on the
static ``record`` tuple, so an unrequested one is not in the compiled program.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._run import CD_RECORDABLE as RECORDABLE   # the names the CD engine records
from ._solver import slot_impulse
from ._walls import WALL_NAMES

__all__ = ["RECORDABLE", "empty_bins", "accumulate", "step_observables"]


def empty_bins(record, scene, dtype):
    n = scene.radius.shape[0]
    bins = {}
    if "impacts" in record:
        bins["impacts"] = jnp.zeros((n,), jnp.int32)
    if "impulse" in record:
        bins["impulse"] = jnp.zeros((n,), dtype)
    if "wall_impulse" in record:
        bins["wall_impulse"] = jnp.zeros((len(WALL_NAMES), 2), dtype)
    return bins


def accumulate(bins, obs):
    return {k: bins[k] + obs[k] for k in bins}


def step_observables(record, scene, pairs, walls, pn, pt, wpn, wpt):
    """Per-step contributions to the requested bins (pairs count for both particles)."""
    obs = {}
    if "impacts" in record:
        hits = jnp.sum(pairs.impact & (pn > 0), axis=0, dtype=jnp.int32)
        if walls is not None:
            hits = hits + jnp.sum(walls.impact & (wpn > 0), axis=0, dtype=jnp.int32)
        obs["impacts"] = hits
    if "impulse" in record:
        tot = jnp.sum(pn, axis=0)
        if walls is not None:
            tot = tot + jnp.sum(wpn, axis=0)
        obs["impulse"] = tot
    if "wall_impulse" in record:
        rows = []
        present = scene.walls.present()
        # the particles push each wall with minus the impulses they receive from it
        on_walls = -jnp.sum(slot_impulse(walls, wpn, wpt), axis=1) if walls is not None else None
        for name in WALL_NAMES:
            rows.append(on_walls[present.index(name)] if name in present else jnp.zeros((2,), pn.dtype))
        obs["wall_impulse"] = jnp.stack(rows)
    return obs

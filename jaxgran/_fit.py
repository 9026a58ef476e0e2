"""Fitting the impulse law's parameters to a measured run: ``fit`` (optax).

The parameters are optimised in an unconstrained space and mapped back by a transform,
so every iterate lies in its range by construction: a bounded interval [lo, hi] by
lo + (hi - lo) sigmoid(u), a half line [lo, inf) by lo + softplus(u).  The default
ranges are the physical ones: 0 <= eps <= 1, mu >= 0, -1 <= beta0 <= 1.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._sensitivity import prepare
from ._types import Params
from ._validate import PARAM_RANGES

__all__ = ["fit", "Bounds"]

_EDGE = 1e-6        # start this far inside a bound: the transform reaches a bound only at infinity


class Bounds:
    """The transform of one parameter between ``lo`` and ``hi`` (``math.inf``: none above)."""

    def __init__(self, lo: float, hi: float):
        self.lo, self.hi = float(lo), float(hi)

    def to_u(self, p: float) -> float:
        if math.isinf(self.hi):
            y = max(p - self.lo, _EDGE)
            return y + math.log(-math.expm1(-y))              # softplus^-1, stable for large y
        s = min(max((p - self.lo) / (self.hi - self.lo), _EDGE), 1 - _EDGE)
        return math.log(s) - math.log1p(-s)

    def to_p(self, u: float) -> float:
        if math.isinf(self.hi):
            p = self.lo + (max(u, 0.0) + math.log1p(math.exp(-abs(u))))
        else:
            p = self.lo + (self.hi - self.lo) / (1 + math.exp(-u)) if u > -700 else self.lo
        return min(max(p, self.lo), self.hi)              # float rounding at saturation, never beyond

    def dp_du(self, u: float) -> float:
        s = 1 / (1 + math.exp(-u)) if u > -700 else 0.0
        return s if math.isinf(self.hi) else (self.hi - self.lo) * s * (1 - s)


def _bounds(wrt, bounds) -> dict:
    bounds = {} if bounds is None else dict(bounds)
    extra = [k for k in bounds if k not in wrt]
    if extra:
        raise ValueError(f"bounds given for {extra}, which are not in wrt = {wrt}")
    out = {}
    for name in wrt:
        lo0, hi0 = PARAM_RANGES[name]
        lo, hi = bounds.get(name, (lo0, hi0))
        lo, hi = float(lo0 if lo is None else lo), float(hi0 if hi is None else hi)
        if not (lo0 <= lo < hi <= hi0):
            raise ValueError(f"bounds[{name!r}] = ({lo}, {hi}) must be an interval inside {name}'s range "
                             f"[{lo0}, {hi0}]")
        out[name] = Bounds(lo, hi)
    return out


def fit(loss, scene, init_params: Params, state, solver, t_end: float, *, wrt=("mu_wall", "eps"),
        optimizer=None, steps: int = 100, bounds=None, every: float | None = None, ensemble=None,
        checkpoint=True, callback=None):
    """Fit ``wrt`` (``Params`` field names) so that ``loss`` of a CD run from ``state`` to
    ``t_end`` is least: ``(fitted Params, history)``.

    Each step runs ``jaxgran.sensitivity`` (one compiled program for the whole fit) and
    one ``optimizer`` update (an ``optax.GradientTransformation``; default
    ``optax.adam(0.05)``) of the unconstrained coordinates u, p = transform(u) (module
    docstring), with the loss divided by its value at the start (losses in SI units are
    tiny -- 1e-10 m^2 -- and adam's eps would swamp their gradients).  ``bounds``: {name: (lo, hi)} inside the physical range (None: the
    range's own bound); every iterate lies inside, so ``Params`` always constructs.
    ``ensemble``/``state`` as for ``sensitivity`` (a list of states averages the loss).
    ``callback(k, params, value)`` is called after each evaluation.

    Returns the last iterate's ``Params`` (after ``steps`` updates) and ``history``:
    ``loss`` (steps,) -- the loss at iterate k -- and, per name, its values (steps + 1,)
    at every iterate, the last being the returned one (NumPy arrays).
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if not isinstance(init_params, Params):
        raise TypeError(f"init_params must be jaxgran.Params, got {type(init_params).__name__}")
    prob = prepare(loss, scene, init_params, state, solver, t_end, wrt=wrt, ensemble=ensemble, every=every,
                   checkpoint=checkpoint, allow_state=False)
    tf = _bounds(prob.wrt, bounds)
    optimizer = optax.adam(0.05) if optimizer is None else optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"optimizer must be an optax.GradientTransformation, got {optimizer!r}")

    dtype = jnp.asarray(prob.state.x).dtype
    u = {k: jnp.asarray(tf[k].to_u(float(prob.theta[k])), dtype) for k in prob.wrt}
    opt_state = optimizer.init(u)
    p_of = lambda uu: {k: tf[k].to_p(float(uu[k])) for k in prob.wrt}
    history = {"loss": []} | {k: [] for k in prob.wrt}
    p = p_of(u)
    scale = None
    for k in range(int(steps)):
        for name in prob.wrt:
            history[name].append(p[name])
        val, g, _ = prob.evaluate({name: jnp.asarray(p[name], dtype) for name in prob.wrt})
        history["loss"].append(float(val))
        if scale is None:   # the optimizer sees loss / loss(start): adam's eps and a learning rate are unit-free
            scale = 1.0 / abs(float(val)) if float(val) != 0 and math.isfinite(float(val)) else 1.0
        current = init_params.replace(**p)   # Params checks the ranges: an iterate out of bounds raises
        if callback is not None:
            callback(k, current, float(val))
        gu = {name: jnp.asarray(scale * float(g[name]) * tf[name].dp_du(float(u[name])), dtype) for name in prob.wrt}
        with jax.numpy_dtype_promotion("standard"):     # optax's own arithmetic mixes int and float
            updates, opt_state = optimizer.update(gu, opt_state, u)
            u = optax.apply_updates(u, updates)
        p = p_of(u)
    for name in prob.wrt:
        history[name].append(p[name])
    fitted = init_params.replace(**p)          # Params checks the ranges: a bound crossed would raise here
    return fitted, {k: np.asarray(v) for k, v in history.items()}


"""Argument checks shared by both engines.

Every check runs only on concrete values (NumPy arrays, Python numbers, or JAX
arrays outside a trace); traced values pass through unchecked, because inside
``jit``/``vmap``/``grad`` their values do not exist yet.  Inside a trace, the
solver reports trouble through ``info`` flags instead (see ``jaxgran.step``).
Errors name the field and the allowed range.
"""

from __future__ import annotations

import numpy as np
import jax

from ._types import Params, Scene, State
from ._walls import WALL_AXES, WALL_NAMES

__all__ = ["is_concrete", "check_params", "check_scene", "check_state", "check_t_end", "check_all"]


def is_concrete(x) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def _values(name, x):
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a if a.size < 8 else 'an array with NaN/Inf'}")
    return a


def check_params(params: Params) -> None:
    if not isinstance(params, Params):
        raise TypeError(f"params must be a jaxgran.Params, got {type(params).__name__}")
    for f in ("eps", "eps_wall"):
        v = getattr(params, f)
        if is_concrete(v):
            a = _values(f"Params.{f}", v)
            if np.any((a < 0) | (a > 1)):
                raise ValueError(f"Params.{f} must be in [0, 1], got {v!r}")
    for f in ("mu", "mu_wall"):
        v = getattr(params, f)
        if is_concrete(v):
            a = _values(f"Params.{f}", v)
            if np.any(a < 0):
                raise ValueError(f"Params.{f} must be >= 0, got {v!r}")
    for f in ("beta0", "beta0_wall"):
        v = getattr(params, f)
        if is_concrete(v):
            a = _values(f"Params.{f}", v)
            if np.any((a < -1) | (a > 1)):
                raise ValueError(f"Params.{f} must be in [-1, 1], got {v!r}")


def check_scene(scene: Scene) -> None:
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a jaxgran.Scene, got {type(scene).__name__}")
    if len(scene.gravity) != 2:
        raise ValueError(f"Scene.gravity must have 2 components (m/s^2), got {scene.gravity!r}")
    if not all(np.isfinite(scene.gravity)):
        raise ValueError(f"Scene.gravity must be finite, got {scene.gravity!r}")
    if not scene.q > 0:
        raise ValueError(f"Scene.q (I = q m r^2) must be > 0, got {scene.q!r}")
    r_shape, m_shape = np.shape(scene.radius), np.shape(scene.mass)
    if len(r_shape) != 1 or r_shape[0] < 1:
        raise ValueError(f"Scene.radius must have shape (N,) with N >= 1, got shape {r_shape}")
    if m_shape != r_shape:
        raise ValueError(f"Scene.mass must have the shape of Scene.radius {r_shape}, got {m_shape}")
    if is_concrete(scene.radius):
        r = _values("Scene.radius", scene.radius)
        if np.any(r <= 0):
            raise ValueError(f"Scene.radius must be > 0 m; particle {int(np.argmin(r))} has {r.min()!r}")
    if is_concrete(scene.mass):
        m = np.asarray(scene.mass, dtype=float)
        if np.any(np.isnan(m)) or np.any(m <= 0) or np.any(np.isinf(m)):
            bad = int(np.flatnonzero(~(m > 0) | np.isinf(m))[0])
            raise ValueError(f"Scene.mass must be finite and > 0 kg; particle {bad} has {m[bad]!r}")
    w = scene.walls
    for name in WALL_NAMES:
        val = getattr(w, name)
        if val is not None and not np.isfinite(val):
            raise ValueError(f"Walls.{name} must be a finite position in m or None, got {val!r}")
    if w.left is not None and w.right is not None and not w.left < w.right:
        raise ValueError(f"Walls.left must be < Walls.right, got left={w.left!r}, right={w.right!r}")
    if w.bottom is not None and w.top is not None and not w.bottom < w.top:
        raise ValueError(f"Walls.bottom must be < Walls.top, got bottom={w.bottom!r}, top={w.top!r}")


def check_state(scene: Scene, state: State) -> None:
    if not isinstance(state, State):
        raise TypeError(f"state must be a jaxgran.State, got {type(state).__name__}")
    n = np.shape(scene.radius)[0]
    for f, shape in (("x", (n, 2)), ("v", (n, 2)), ("omega", (n,))):
        s = np.shape(getattr(state, f))
        if s != shape:
            raise ValueError(f"State.{f} must have shape {shape} for N = {n} particles, got {s}")
    if np.shape(state.t) != ():
        raise ValueError(f"State.t must be a scalar, got shape {np.shape(state.t)}")
    for f in ("x", "v", "omega", "t"):
        val = getattr(state, f)
        if is_concrete(val):
            a = np.asarray(val, dtype=float)
            if not np.all(np.isfinite(a)):
                idx = np.argwhere(~np.isfinite(a))[0]
                raise ValueError(f"State.{f} must be finite; NaN/Inf at index {tuple(int(i) for i in idx)}")
    if is_concrete(state.x) and is_concrete(scene.radius):
        x, w = np.asarray(state.x, float), scene.walls
        for name, (axis, sign) in WALL_AXES.items():
            pos = getattr(w, name)
            if pos is None:
                continue
            # centre on the wrong side of the wall (an overlap with the wall is allowed)
            bad = np.flatnonzero(sign * (x[:, axis] - pos) < 0)
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"particle {i} at x = {tuple(float(c) for c in x[i])} lies outside Walls.{name} = {pos!r} "
                    f"({bad.size} particle(s) outside)")


def check_t_end(state: State, t_end) -> None:
    if isinstance(t_end, bool) or not isinstance(t_end, (int, float, np.floating, np.integer)):
        if not is_concrete(t_end):
            raise TypeError("t_end must be a concrete number (it sets the number of steps), got a traced value")
        if np.shape(t_end) != ():
            raise TypeError(f"t_end must be a scalar number of seconds, got shape {np.shape(t_end)}")
    t_end = float(t_end)
    if not np.isfinite(t_end):
        raise ValueError(f"t_end must be finite, got {t_end!r}")
    if is_concrete(state.t) and t_end < float(state.t):
        raise ValueError(f"t_end must be >= the state's time t = {float(state.t)!r} s, got {t_end!r}")


def check_all(scene, params, state) -> None:
    check_scene(scene)
    check_params(params)
    check_state(scene, state)

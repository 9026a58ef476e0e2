"""Argument checks and conversions shared by both engines.

``prepare`` runs at the top of every public entry point (``step``, ``rollout``,
``simulate``, ``init_contacts``, ``jaxgran.ed.simulate``); ``check`` is the
public form.  What is checked where:

- always (shapes and types exist under a trace too): argument types, the
  shapes of every field against N = len(Scene.radius), walls in order and
  finite, gravity a finite 2-vector, the spheres fitting between the walls when
  the radii are concrete;
- on concrete values only (NumPy arrays, Python numbers, JAX arrays outside a
  trace): radius and mass finite and > 0, eps in [0, 1], mu >= 0, beta0 in
  [-1, 1], x, v, omega, t finite, every centre inside the walls.  Inside
  ``jit``/``vmap``/``grad`` these values do not exist yet; ``check`` then
  returns them as one traced boolean instead of raising.

Integer and list inputs are converted to the float dtype in use (that of
``State.x`` when it is a float array, else JAX's default float); booleans,
strings and other objects are rejected with a TypeError naming the field.
Errors name the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np
import jax
import jax.numpy as jnp

from ._types import Params, Scene, Solver, State
from ._walls import WALL_AXES, WALL_NAMES

__all__ = ["is_concrete", "prepare", "check", "check_t_end", "check_params_values"]

PARAM_RANGES = {"eps": (0.0, 1.0), "eps_wall": (0.0, 1.0), "mu": (0.0, math.inf), "mu_wall": (0.0, math.inf),
                "beta0": (-1.0, 1.0), "beta0_wall": (-1.0, 1.0)}


def is_concrete(x) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


# ---------------------------------------------------------------- conversion

def _float_dtype(x):
    kind = getattr(np.asarray(x) if isinstance(x, (list, tuple)) else x, "dtype", None)
    if kind is not None and np.issubdtype(kind, np.floating):
        return jax.dtypes.canonicalize_dtype(kind)
    return jax.dtypes.canonicalize_dtype(np.float64)


def _as_float(name, val, dtype, xp):
    """``val`` as a float of ``dtype`` where it is an int or a list; TypeError for non-numbers."""
    if val is None or isinstance(val, jax.core.Tracer):
        return val
    if isinstance(val, (bool, np.bool_)):
        raise TypeError(f"{name} must be a number or a float array, got the boolean {val!r}")
    if isinstance(val, numbers.Integral):
        return float(val)
    if isinstance(val, numbers.Real):
        return val
    if isinstance(val, (list, tuple)):
        try:
            arr = np.asarray(val)
        except ValueError as e:
            raise TypeError(f"{name} must be a rectangular array of numbers, got a ragged {type(val).__name__}") from e
    elif hasattr(val, "dtype") and hasattr(val, "shape"):
        arr = val
    else:
        raise TypeError(f"{name} must be a number or a float array, got {type(val).__name__}")
    kind = np.dtype(arr.dtype).kind
    if kind == "f" and arr is val:
        return val
    if kind not in "iuf":
        raise TypeError(f"{name} must be a number or a float array, got an array of dtype {arr.dtype}")
    return xp.asarray(arr, dtype)


def _convert(scene, params, state, dtype, xp):
    if scene is not None:
        new = {f: _as_float(f"Scene.{f}", getattr(scene, f), dtype, xp) for f in ("radius", "mass")}
        if any(new[f] is not getattr(scene, f) for f in new):
            scene = dataclasses.replace(scene, **new)
    if params is not None:
        new = {f: _as_float(f"Params.{f}", getattr(params, f), dtype, xp) for f in PARAM_RANGES}
        if any(new[f] is not getattr(params, f) for f in new):
            params = dataclasses.replace(params, **new)
    if state is not None:
        new = {f: _as_float(f"State.{f}", getattr(state, f), dtype, xp) for f in ("x", "v", "omega", "t")}
        if any(new[f] is not getattr(state, f) for f in new):
            state = dataclasses.replace(state, **new)
    return scene, params, state


# ---------------------------------------------------------------- static checks

def _types(scene, params, state, solver, need_solver):
    for name, val, cls in (("scene", scene, Scene), ("params", params, Params), ("state", state, State)):
        if val is not None and not isinstance(val, cls):
            raise TypeError(f"{name} must be a jaxgran.{cls.__name__}, got {type(val).__name__}")
    if (need_solver or solver is not None) and not isinstance(solver, Solver):
        raise TypeError(f"solver must be a jaxgran.Solver, got {type(solver).__name__}")


def _check_walls_and_gravity(scene):
    if len(scene.gravity) != 2:
        raise ValueError(f"Scene.gravity must have 2 components (m/s^2), got {scene.gravity!r}")
    if not all(np.isfinite(scene.gravity)):
        raise ValueError(f"Scene.gravity must be finite, got {scene.gravity!r}")
    if not scene.q > 0:
        raise ValueError(f"Scene.q (I = q m r^2) must be > 0, got {scene.q!r}")
    w = scene.walls
    for name in WALL_NAMES:
        val = getattr(w, name)
        if val is None:
            continue
        if isinstance(val, bool) or not isinstance(val, numbers.Real):
            raise TypeError(f"Walls.{name} must be a position in m (a number) or None, got {val!r}")
        if not math.isfinite(val):
            raise ValueError(f"Walls.{name} must be a finite position in m or None, got {val!r}")
    if w.left is not None and w.right is not None and not w.left < w.right:
        raise ValueError(f"Walls.left must be < Walls.right, got left={w.left!r}, right={w.right!r}")
    if w.bottom is not None and w.top is not None and not w.bottom < w.top:
        raise ValueError(f"Walls.bottom must be < Walls.top, got bottom={w.bottom!r}, top={w.top!r}")


def _check_shapes(scene, params, state, batched, scalar_params):
    r_shape = np.shape(scene.radius)
    if len(r_shape) != 1 or r_shape[0] < 1:
        raise ValueError(f"Scene.radius must have shape (N,) with N >= 1, got shape {r_shape}")
    n = r_shape[0]
    if np.shape(scene.mass) != r_shape:
        raise ValueError(f"Scene.mass has shape {np.shape(scene.mass)} but Scene.radius has shape {r_shape}: "
                         f"both must be (N,)")
    if params is not None and scalar_params:
        for f in PARAM_RANGES:
            s = np.shape(getattr(params, f))
            if s != ():
                raise ValueError(f"one parameter set per run: Params.{f} must be a scalar, got shape {s} "
                                 "(batch with jax.vmap over jaxgran.rollout, or loop)")
    if state is None:
        return
    xs = np.shape(state.x)
    lead = xs[:-2] if batched else ()
    for f, want in (("x", lead + (n, 2)), ("v", lead + (n, 2)), ("omega", lead + (n,)), ("t", ())):
        s = np.shape(getattr(state, f))
        if f == "t" and batched and s == lead:
            continue
        if s != want:
            which = "Scene.radius has shape (%d,)" % n if f != "t" else "a time is a scalar"
            raise ValueError(f"State.{f} has shape {s} but {which}: State.{f} must have shape {want}")


# ---------------------------------------------------------------- value rules
# A rule is (inputs, ok(xp, *inputs), message()): ok runs on NumPy copies of
# concrete inputs, or on the tracers with jax.numpy (``check`` under a trace).

def _value_rules(scene, params, state):
    rules = []
    if params is not None:
        for f, (lo, hi) in PARAM_RANGES.items():
            val = getattr(params, f)
            rules.append(((val,), _param_ok(lo, hi), _param_msg(f, val, lo, hi)))
    if scene is not None:
        for f, unit in (("radius", "m"), ("mass", "kg")):
            val = getattr(scene, f)
            rules.append(((val,), lambda xp, a: xp.all(xp.isfinite(a) & (a > 0)), _positive_msg(f, val, unit)))
        rules += _fit_rules(scene)
    if state is not None:
        for f in ("x", "v", "omega", "t"):
            val = getattr(state, f)
            rules.append(((val,), lambda xp, a: xp.all(xp.isfinite(a)), _finite_msg(f, val)))
        if scene is not None:
            rules += _inside_rules(scene, state)
    return rules


def _param_ok(lo, hi):
    if hi < math.inf:
        return lambda xp, a: xp.all(xp.isfinite(a) & (a >= lo) & (a <= hi))
    return lambda xp, a: xp.all(xp.isfinite(a) & (a >= lo))


def _param_msg(f, val, lo, hi):
    def msg():
        rng = f"in [{lo:g}, {hi:g}]" if hi < math.inf else f">= {lo:g}"
        return f"Params.{f} must be {rng}, got {val!r}"
    return msg


def _positive_msg(f, val, unit):
    def msg():
        a = np.asarray(val, float)
        i = int(np.flatnonzero(~(np.isfinite(a) & (a > 0)))[0])
        return f"Scene.{f} must be finite and > 0 {unit}; particle {i} has {a[i]!r}"
    return msg


def _finite_msg(f, val):
    def msg():
        a = np.asarray(val, float)
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0]) if a.ndim else ()
        return f"State.{f} must be finite; NaN/Inf at index {idx}"
    return msg


def _fit_rules(scene):
    rules, w, r = [], scene.walls, scene.radius
    for lo, hi in (("left", "right"), ("bottom", "top")):
        a, b = getattr(w, lo), getattr(w, hi)
        if a is None or b is None:
            continue
        gap = b - a

        def msg(lo=lo, hi=hi, a=a, b=b, gap=gap):
            d = 2 * np.asarray(r, float)
            i = int(np.argmax(d))
            return (f"Scene.radius: particle {i} of diameter {d[i]!r} m cannot fit between Walls.{lo} = {a!r} and "
                    f"Walls.{hi} = {b!r} (a gap of {gap!r} m); widen the walls or shrink the sphere")
        rules.append(((r,), lambda xp, rad, gap=gap: xp.all(2 * rad <= gap), msg))
    return rules


def _inside_rules(scene, state):
    rules, x, w = [], state.x, scene.walls
    for name, (axis, sign) in WALL_AXES.items():
        pos = getattr(w, name)
        if pos is None:
            continue

        def msg(name=name, axis=axis, sign=sign, pos=pos):
            xs = np.asarray(x, float)
            bad = np.argwhere(sign * (xs[..., axis] - pos) < 0)
            i = tuple(int(k) for k in bad[0])
            where = "particle %s" % (i[0] if len(i) == 1 else i)
            return (f"{where} at x = {tuple(float(c) for c in xs[i])} lies outside Walls.{name} = {pos!r} "
                    f"({len(bad)} particle(s) outside; State.x must put every centre between the walls)")
        # a centre on the wrong side of the wall; an overlap with the wall is allowed
        rules.append(((x,), lambda xp, a, axis=axis, sign=sign, pos=pos: xp.all(sign * (a[..., axis] - pos) >= 0),
                      msg))
    return rules


def _run_rules(rules, traced_ok):
    """Raise on the first failing concrete rule; AND the traced ones (None if there are none)."""
    ok = None
    for inputs, pred, msg in rules:
        if any(v is None for v in inputs):
            continue
        if is_concrete(inputs):
            with np.errstate(invalid="ignore"):
                good = bool(pred(np, *(np.asarray(v) for v in inputs)))
            if not good:
                raise ValueError(msg())
        elif traced_ok:
            good = pred(jnp, *inputs)
            ok = good if ok is None else ok & good
    return ok


# ---------------------------------------------------------------- entry points

def prepare(scene, params, state, solver=None, *, need_solver=True, batched=False, dtype=None, numpy=False):
    """Check the inputs of an entry point and return (scene, params, state) converted.

    ``params`` or ``state`` may be None (``init_contacts`` takes no params).
    ``batched``: ``State`` may carry leading batch axes (``init_contacts``).
    ``dtype``: the float dtype of converted ints and lists (None: see module
    docstring); ``numpy``: convert to NumPy arrays (the ED engine) instead of JAX.
    """
    _types(scene, params, state, solver, need_solver)
    if dtype is None:
        dtype = _float_dtype(state.x) if state is not None else jax.dtypes.canonicalize_dtype(np.float64)
    scene, params, state = _convert(scene, params, state, dtype, np if numpy else jnp)
    _check_walls_and_gravity(scene)
    _check_shapes(scene, params, state, batched, scalar_params=not batched)
    _run_rules(_value_rules(scene, params, state), traced_ok=False)
    return scene, params, state


def check(scene: Scene, params: Params, state: State, solver: Solver | None = None):
    """Check a simulation's inputs as ``simulate``, ``step`` and ``rollout`` do.

    Raises TypeError or ValueError, naming the field, for a wrong type or shape,
    and for a bad concrete value (radius or mass <= 0, eps outside [0, 1],
    mu < 0, beta0 outside [-1, 1], NaN/Inf in the state, a centre outside the
    walls, a sphere wider than the walls' gap).  Returns True when every value
    is concrete.  Inside ``jit``/``vmap``/``grad`` (inputs built in a trace)
    the value checks cannot raise: it returns them as a traced boolean, True
    when all pass, to return from the traced function and test outside::

        scene, params, state, ok = jax.jit(build_and_check)(...)
        assert ok
    """
    _types(scene, params, state, solver, need_solver=False)
    _check_walls_and_gravity(scene)
    _check_shapes(scene, params, state, batched=False, scalar_params=False)
    for name, val in (("Scene.radius", scene.radius), ("Scene.mass", scene.mass), ("State.x", state.x),
                      ("State.v", state.v), ("State.omega", state.omega), ("State.t", state.t),
                      *((f"Params.{f}", getattr(params, f)) for f in PARAM_RANGES)):
        _as_float(name, val, jnp.float32, np)   # TypeError for a non-number; converts nothing
    ok = _run_rules(_value_rules(scene, params, state), traced_ok=True)
    return True if ok is None else ok


def check_params_values(params: Params) -> None:
    """The range checks of ``Params`` at construction, on concrete numbers only.

    Skips tracers and anything that is not a number or a numeric array, so
    ``vmap``'s ``in_axes`` (ints and None) and batched arrays still construct.
    """
    for f, (lo, hi) in PARAM_RANGES.items():
        val = getattr(params, f)
        if val is None or isinstance(val, (bool, jax.core.Tracer)):
            continue
        if not (isinstance(val, numbers.Real) or (hasattr(val, "dtype") and np.dtype(val.dtype).kind in "iuf")):
            continue
        with np.errstate(invalid="ignore"):
            good = bool(_param_ok(lo, hi)(np, np.asarray(val)))
        if not good:
            raise ValueError(_param_msg(f, val, lo, hi)())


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

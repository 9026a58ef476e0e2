"""Losses over a run's records, as JAX functions to differentiate (``jaxgran.sensitivity``,
``jaxgran.fit``).

A loss is a ``Loss``: a callable ``records -> scalar`` that also names the records it
needs (``loss.record``), so that the run computes only those.  ``records`` is the dict
``jaxgran.simulate`` returns, with the traced entries as JAX arrays: ``x`` (K+1, N, 2) m,
``v`` (K+1, N, 2) m/s, ``omega`` (K+1, N) rad/s, ``impacts`` (K, N), ``impulse`` (K, N)
kg m/s, ``wall_impulse`` (K, 4, 2) kg m/s; the time grid ``t`` and ``t_bins`` (K+1,) s
stays NumPy (it is static), so times are looked up as ``jaxgran.records`` does (a time
must be an output time).  Losses add (``a + b``) and scale (``w * a``).

The observables below are ``jaxgran.observables``' definitions in JAX
(``tests/test_losses.py`` checks that they agree on a run), with one difference: profile
layers are fixed edges given by the caller, not placed from the data, since a loss must
compare the same layers in the run and in the target.  Layer membership is piecewise
constant in the heights, so a profile's gradient flows through the velocities (K) or the
impulses (pp), not through which layer a sphere is in.
"""

from __future__ import annotations

import numbers

import jax.numpy as jnp
import numpy as np

from ._walls import WALL_NAMES
from .records import MissingRecordError, frame_index, time_index

__all__ = ["Loss", "centre_of_mass", "kinetic_profile", "pressure_profile", "wall_impulse_sum",
           "com_height", "com_position", "com_velocity", "trajectory", "wall_impulse", "kinetic_profile_error",
           "pressure_profile_error"]

_COMPONENTS = {"x": 0, "y": 1, "z": 1}


class Loss:
    """A scalar function of a run's records that names what it needs.

    ``fn(records) -> scalar``; ``record``: the ``record=`` names the run must compute
    (``"states"``, ``"impacts"``, ``"impulse"``, ``"wall_impulse"``); ``units``: the
    units of the value, for reports.
    """

    def __init__(self, fn, record, units: str = "", name: str = "loss"):
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {fn!r}")
        self.fn, self.record, self.units, self.name = fn, tuple(sorted(set(record))), units, name

    def __call__(self, records):
        return self.fn(records)

    def __add__(self, other):
        if not isinstance(other, Loss):
            return NotImplemented
        return Loss(lambda r: self(r) + other(r), self.record + other.record, "mixed" if self.units != other.units
                    else self.units, f"({self.name} + {other.name})")

    def __rmul__(self, w):
        if isinstance(w, bool) or not isinstance(w, numbers.Real):
            return NotImplemented
        w = float(w)
        return Loss(lambda r: w * self(r), self.record, self.units, f"{w:g} {self.name}")

    def __repr__(self):
        return f"Loss({self.name}, record={self.record}, units={self.units!r})"


def _get(records, key):
    if not isinstance(records, dict):
        raise TypeError(f"records must be a dict (as returned by simulate), got {type(records).__name__}")
    if key not in records:
        raise MissingRecordError(f"records has no {key!r}; it has {sorted(records)}")
    return records[key]


def _weights(scene):
    m = jnp.asarray(scene.mass)
    return m / jnp.sum(m)


# ------------------------------------------------------------------ observables in JAX

def centre_of_mass(records, scene) -> dict:
    """Mass-weighted centre of mass per output time, as ``observables.centre_of_mass``:
    ``x``, ``z`` (K+1,) m and ``v_x``, ``v_z`` (K+1,) m/s (JAX arrays)."""
    x, v = _get(records, "x"), _get(records, "v")
    w = _weights(scene).astype(x.dtype)
    return {"x": x[..., 0] @ w, "z": x[..., 1] @ w, "v_x": v[..., 0] @ w, "v_z": v[..., 1] @ w}


def _edges(edges):
    e = np.asarray(edges, float)
    if e.ndim != 1 or e.size < 2 or not np.all(np.diff(e) > 0):
        raise ValueError(f"edges must be increasing layer edges (L+1,) in m, got {edges!r}")
    if not np.allclose(np.diff(e), e[1] - e[0], rtol=1e-6, atol=0):
        raise ValueError("edges must be evenly spaced (layers of one thickness dz)")
    return e


def _membership(z, e):
    """(L, ...) float mask: the centre at height z lies in layer [e_l, e_l+1)."""
    dz = float(e[1] - e[0])
    lay = jnp.floor((z - float(e[0])) / dz)
    return (lay[None] == jnp.arange(len(e) - 1, dtype=z.dtype).reshape((-1,) + (1,) * z.ndim)).astype(z.dtype)


def kinetic_profile(records, t, edges):
    """K(z) at the output time ``t`` (s) in the layers ``edges`` (L+1,) m: ``(K, count)``.

    K (L,) m^2/s^2 is the mean |v|^2 over the spheres whose centre lies in the layer
    (mass disregarded, relative to the walls: ``observables.kinetic_profile``), 0 in an
    empty layer (where the observable has NaN); count (L,) the spheres per layer."""
    e = _edges(edges)
    k = frame_index(records, t)
    x, v = _get(records, "x")[k], _get(records, "v")[k]
    mem = _membership(x[:, 1], e)                       # (L, N)
    count = jnp.sum(mem, axis=1)
    s = mem @ jnp.sum(v * v, axis=1)
    return s / jnp.maximum(count, 1), count


def pressure_profile(records, t, window, edges):
    """pp(z, t) (eq. 4) in the layers ``edges`` (L+1,) m, (L,) kg m/s: the sum of |dP_n|
    received by the spheres of each layer over the bins of [t, t + window), each bin's
    impulse in the layer of the sphere at the bin's start (``observables.pressure_profile``).
    Needs records "states" and "impulse"."""
    e = _edges(edges)
    tb = np.asarray(_get(records, "t_bins"), float)
    k0 = time_index(tb, t, "t")
    k1 = time_index(tb, float(tb[k0]) + float(window), "t + window")
    if k1 <= k0:
        raise ValueError(f"window = {window!r} s covers no bin")
    z = _get(records, "x")[k0:k1, :, 1]                 # (m, N) heights at each bin start
    imp = _get(records, "impulse")[k0:k1]
    return jnp.sum(_membership(z, e) * imp[None], axis=(1, 2))


def wall_impulse_sum(records, wall: str, t0: float, t1: float):
    """Impulse (2,) kg m/s of the spheres on ``wall`` over the bins of [t0, t1), both bin edges."""
    if wall not in WALL_NAMES:
        raise ValueError(f"wall must be one of {WALL_NAMES}, got {wall!r}")
    tb = np.asarray(_get(records, "t_bins"), float)
    k0, k1 = time_index(tb, t0, "t0"), time_index(tb, t1, "t1")
    if k1 <= k0:
        raise ValueError(f"t1 = {t1!r} s must come after t0 = {t0!r} s")
    return jnp.sum(_get(records, "wall_impulse")[k0:k1, WALL_NAMES.index(wall)], axis=0)


# ------------------------------------------------------------------ loss factories

def _component(component):
    if component not in _COMPONENTS:
        raise ValueError(f"component must be 'x' or 'z' (or 'y'), got {component!r}")
    return _COMPONENTS[component]


def _times(times):
    ts = np.atleast_1d(np.asarray(times, float))
    if ts.ndim != 1 or ts.size == 0 or not np.all(np.isfinite(ts)):
        raise ValueError(f"times must be one or more finite output times in s, got {times!r}")
    return ts


def _target(target, n, what):
    if target is None:
        return None
    tg = np.broadcast_to(np.asarray(target, float), (n,)) if np.ndim(target) == 0 else np.asarray(target, float)
    if tg.shape != (n,):
        raise ValueError(f"target has shape {tg.shape}, but {what} has {n} entries")
    return tg


def _squared_error(values, target):
    tg = jnp.asarray(target, values.dtype)
    return jnp.mean((values - tg) ** 2)


def com_position(scene, times, target=None, component: str = "z") -> Loss:
    """Centre-of-mass position at the output ``times`` (s).

    Without ``target``: the mean over ``times`` of the position's ``component`` ("z"
    vertical, "x" horizontal), m.  With ``target`` (a number or one per time, m): the
    mean squared difference, m^2.  Needs record "states"."""
    return _com_loss(scene, times, target, component, "", ("m", "m^2"))


def _com_loss(scene, times, target, component, prefix, units):
    """The centre of mass's ``prefix + component`` ("z"/"x", "v_z"/"v_x") at the output
    ``times``: their mean, or with ``target`` the mean squared difference; ``units`` of each."""
    ts, axis = _times(times), _component(component)
    tg = _target(target, ts.size, "times")
    key = prefix + ("z" if axis else "x")

    def fn(records):
        c = centre_of_mass(records, scene)[key]
        vals = c[jnp.asarray([frame_index(records, t) for t in ts])]
        return jnp.mean(vals) if tg is None else _squared_error(vals, tg)
    return Loss(fn, ("states",), units[0] if tg is None else units[1], f"com_{key}")


def com_height(scene, times, target=None) -> Loss:
    """``com_position(scene, times, target, "z")``: the centre of mass's height, m (m^2 with a target)."""
    return com_position(scene, times, target, "z")


def com_velocity(scene, times, target=None, component: str = "z") -> Loss:
    """Centre-of-mass velocity at the output ``times`` (s): the mean of its ``component``,
    m/s, or with ``target`` (m/s) the mean squared difference, m^2/s^2.  Needs "states"."""
    return _com_loss(scene, times, target, component, "v_", ("m/s", "m^2/s^2"))


def trajectory(times, target) -> Loss:
    """Mean squared distance of every sphere's centre from ``target`` (T, N, 2) m at the
    output ``times`` (T,) s, m^2: the loss to fit a run to a recorded one of the same
    spheres (for example ``target = records["x"][frames]`` of an experiment).  Needs "states"."""
    ts = _times(times)
    tg = np.asarray(target, float)
    if tg.ndim != 3 or tg.shape[0] != ts.size or tg.shape[2] != 2:
        raise ValueError(f"target must have shape (T, N, 2) with T = {ts.size} times, got {tg.shape}")

    def fn(records):
        x = _get(records, "x")[jnp.asarray([frame_index(records, t) for t in ts])]
        if x.shape != tg.shape:
            raise ValueError(f"target has shape {tg.shape} but the run has {x.shape}")
        return jnp.mean(jnp.sum((x - jnp.asarray(tg, x.dtype)) ** 2, axis=-1))
    return Loss(fn, ("states",), "m^2", "trajectory")


def wall_impulse(wall: str, t0: float, t1: float, target=None, component: str = "z") -> Loss:
    """The impulse of the spheres on ``wall`` over [t0, t1) (s, bin edges), ``component``
    "z" (vertical: the friction a side wall carries; the load on the floor) or "x": kg m/s,
    or with ``target`` (kg m/s) its squared difference, (kg m/s)^2.  Needs "wall_impulse"."""
    axis = _component(component)
    if wall not in WALL_NAMES:
        raise ValueError(f"wall must be one of {WALL_NAMES}, got {wall!r}")
    tg = _target(target, 1, "the impulse")

    def fn(records):
        p = wall_impulse_sum(records, wall, t0, t1)[axis]
        return p if tg is None else _squared_error(p[None], tg)
    return Loss(fn, ("wall_impulse",), "kg m/s" if tg is None else "(kg m/s)^2", f"wall_impulse_{wall}")


def kinetic_profile_error(t, edges, target) -> Loss:
    """Mean squared difference of K(z) at output time ``t`` (s) from ``target`` (L,)
    m^2/s^2 over the layers ``edges`` (L+1,) m where the target is finite (a NaN target
    layer, empty in the experiment, is left out): m^4/s^4.  Needs "states"."""
    e = _edges(edges)
    tg = _target(target, len(e) - 1, "the layers")
    keep = np.isfinite(tg)
    if not keep.any():
        raise ValueError("target has no finite layer")

    def fn(records):
        kin, _ = kinetic_profile(records, t, e)
        return jnp.mean((kin[np.flatnonzero(keep)] - jnp.asarray(tg[keep], kin.dtype)) ** 2)
    return Loss(fn, ("states",), "m^4/s^4", "kinetic_profile")


def pressure_profile_error(t, window, edges, target) -> Loss:
    """Mean squared difference of pp(z) over [t, t + window) (s) from ``target`` (L,)
    kg m/s over the layers ``edges`` (L+1,) m: (kg m/s)^2.  Needs "states", "impulse"."""
    e = _edges(edges)
    tg = _target(target, len(e) - 1, "the layers")

    def fn(records):
        pp = pressure_profile(records, t, window, e)
        return jnp.mean((pp - jnp.asarray(tg, pp.dtype)) ** 2)
    return Loss(fn, ("impulse", "states"), "(kg m/s)^2", "pressure_profile")

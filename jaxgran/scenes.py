"""Ready-made scenes: the paper's falling pile, and small helpers for tests and demos.

Every builder returns ``(scene, params, state)``: plain ``jaxgran`` objects whose
arrays were built in NumPy float64 and converted with ``jnp.asarray`` -- float32
by default, float64 when the user has enabled ``jax_enable_x64`` (no dtype is
forced).

The paper (Luding, Duran, Clement, Rajchenbach 1996, section 2) starts from
N = 1562 spheres of diameter d = 1 mm on a triangular lattice of lattice constant
d (1 + Delta), Delta = 0.01, in a box of width L = 20.2 d; rows alternate 20 and
19 spheres.  The particles are numbered 1..N bottom to top, left to right
(``paper_index``/``paper_number`` convert); #371 is then the right-most sphere of
row 18, touching the right wall, and #390, #409, #428 follow its upper-left
diagonal, as in the paper's Figures 1c and 3.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from ._types import Params, Scene, State, Walls

__all__ = ["hex_lattice", "paper_index", "paper_number", "falling_pile", "PRESETS",
           "relaxed_cache_dir", "relaxed_file_name",
           "PAPER_N", "PAPER_TRACKED", "tracked_particles", "bouncing_ball", "box_gas", "zigzag_column", "janssen_floor_force"]

PAPER_N = 1562
"""Number of spheres in the paper's simulations."""

# The paper's two parameter sets (section 3, and the caption of Figure 1).
PRESETS = {
    # Fig. 1a: eps = 0.96, eps_w = 0.92, mu = 0.5, mu_w = 1.0, beta0 = beta0_w = 0.2
    "a": dict(eps=0.96, eps_wall=0.92, mu=0.5, mu_wall=1.0, beta0=0.2, beta0_wall=0.2),
    # Fig. 1b: "mu_w = mu = 0.5, eps_w = eps = 0.9, all other parameters the same as (a)"
    "b": dict(eps=0.9, eps_wall=0.9, mu=0.5, mu_wall=0.5, beta0=0.2, beta0_wall=0.2),
}

_DATA_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
_PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(Params))


def hex_lattice(n: int, width: float, d: float = 1e-3, delta: float = 0.01,
                rows_of: Sequence[int] = (20, 19), x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    """Centres of ``n`` spheres on a triangular lattice filling rows bottom to top.

    Lattice constant a = d (1 + delta).  Row ``r`` (r = 0, 1, ...) holds
    ``rows_of[r % len(rows_of)]`` spheres at height y = y0 + d/2 + r sqrt(3)/2 a;
    a row of m spheres starts at x = x0 + d/2 + (M - m) a/2, M = max(rows_of),
    so for the default (20, 19): even rows x = x0 + d/2 + k a (k = 0..19), odd
    rows x = x0 + d/2 + a/2 + k a (k = 0..18).  The last row may be partial
    (filled from the left).  Order: bottom to top, left to right -- index i is
    the paper's particle number i + 1.

    ``width`` is the box width (m): every sphere must fit in [x0, x0 + width],
    else ValueError.  Returns a NumPy float64 array of shape (n, 2), in metres.
    """
    n = _positive_int("n", n)
    rows_of = tuple(rows_of)
    if not rows_of or any(isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1
                          for m in rows_of):
        raise ValueError(f"rows_of must be a non-empty sequence of positive ints, got {rows_of!r}")
    if not d > 0:
        raise ValueError(f"d must be > 0 m, got {d!r}")
    if not delta >= 0:
        raise ValueError(f"delta must be >= 0, got {delta!r}")
    a = d * (1.0 + delta)
    m_max = max(rows_of)
    span = d + (m_max - 1) * a
    if span > width * (1 + 1e-12):
        raise ValueError(f"a row of {m_max} spheres spans {span!r} m, more than width = {width!r} m")
    xs, ys = [], []
    row = 0
    while len(xs) < n:
        m = rows_of[row % len(rows_of)]
        take = min(m, n - len(xs))
        k = np.arange(take)
        xs.extend(x0 + d / 2 + (m_max - m) * a / 2 + k * a)
        ys.extend(np.full(take, y0 + d / 2 + row * math.sqrt(3) / 2 * a))
        row += 1
    return np.stack([np.asarray(xs, float), np.asarray(ys, float)], axis=1)


def paper_index(number: int, n: int = PAPER_N) -> int:
    """Array index of the paper's particle ``#number`` (numbered 1..n): number - 1."""
    if isinstance(number, bool) or not isinstance(number, (int, np.integer)):
        raise TypeError(f"particle number must be an int, got {number!r}")
    if not 1 <= number <= n:
        raise ValueError(f"particle number must be in 1..{n}, got {number}")
    return int(number) - 1


def paper_number(index: int, n: int = PAPER_N) -> int:
    """The paper's particle number (1..n) of array index ``index``: index + 1."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"particle index must be an int, got {index!r}")
    if not 0 <= index < n:
        raise ValueError(f"particle index must be in 0..{n - 1}, got {index}")
    return int(index) + 1


PAPER_TRACKED = (371, 390, 409, 428)
"""The paper's tracked particles (numbers): #371, the right-most sphere of row 18
by the right wall, and #390, #409, #428 on its upper-left diagonal (Figs. 1-4)."""


def tracked_particles(n: int = PAPER_N) -> tuple:
    """The tracked particles (paper numbers) of a pile of ``n`` spheres: ``PAPER_TRACKED``
    for the paper's pile.  A pile of fewer than 428 spheres gets the same pattern lower
    down: the right-most sphere #(39k + 20) of the highest full 20-sphere row 2k that
    leaves three rows above it, and +19, +38, +57 (at least 20 spheres; fewer rows drop
    the missing ones)."""
    k = max(0, min(9, (n - 77) // 39))
    return tuple(m for m in (39 * k + 20 + 19 * j for j in range(4)) if m <= n)


def falling_pile(preset: str = "b", n: int = PAPER_N, seed: int = 0, *, d: float = 1e-3,
                 density: float = 2500.0, width_d: float = 20.2, delta: float = 0.01,
                 v_rms: float = 0.05, bottom: bool = False, relaxed: bool = True,
                 thermostat: bool = True, t_relax: float | None = None, settle: float = 0.0,
                 **param_overrides):
    """The paper's falling pile of glass spheres: ``(scene, params, state)``.

    Geometry: ``n`` spheres of diameter ``d`` (m) and mass density ``density``
    (kg/m^3; mass = density 4/3 pi r^3, solid spheres, q = 2/5) on
    ``hex_lattice(n, width_d * d, d, delta)``, between the walls x = 0 and
    x = width_d d, gravity (0, -9.81) m/s^2, and a floor at y = 0 only if
    ``bottom`` (default False: the scene at t = 0, when the paper removes the
    bottom and the pile starts to fall).

    Parameters: ``preset`` "a" (Fig. 1a: eps = 0.96, eps_wall = 0.92, mu = 0.5,
    mu_wall = 1.0, beta0 = beta0_wall = 0.2) or "b" (Fig. 1b: eps = eps_wall =
    0.9, mu = mu_wall = 0.5, beta0 = beta0_wall = 0.2); any ``Params`` field can
    be overridden by keyword (``falling_pile("b", mu_wall=0.8)``).

    Initial velocities: Gaussian from ``numpy.random.default_rng(seed)``, shifted
    to zero mean and rescaled so that sqrt(<|v|^2>) = ``v_rms`` exactly (m/s, the
    paper's 0.05); zero spin, t = 0.

    Initial state (``relaxed=True``, the default): prepared as in the paper --
    the lattice with those random velocities is relaxed with the bottom in place
    under elastic, smooth conditions until its density and energy profiles are
    stationary, thermostatted at ``v_rms`` (``jaxgran.relaxation.relax``: an
    event-driven run of 50-150 ms), then t is reset to 0.  The relaxed state
    for the default arguments ships with the package (``jaxgran/data``); any
    other is computed once (a few seconds for the paper's pile) and cached in
    ``relaxed_cache_dir()`` (``$JAXGRAN_CACHE``, else ``$XDG_CACHE_HOME/jaxgran``,
    else ``~/.cache/jaxgran``).  The cache key holds n, seed, d, delta,
    width_d, v_rms and the relaxation method's version, not the preset or the
    density (elastic smooth dynamics of equal spheres does not depend on them).
    The particles keep their lattice numbers (``paper_index``).
    ``relaxed=False``: the unrelaxed lattice with the random velocities.
    Positions and velocities are float64 NumPy values converted with
    ``jnp.asarray`` like every builder's.

    Choices the paper leaves open (``docs/paper-open-choices.md``; the defaults
    are today's protocol, and only non-default values enter the cache key):
    ``thermostat=False`` relaxes without rescaling the velocities after the
    start (``relax(thermostat=False)``: the pile heats as it settles);
    ``t_relax`` (s) relaxes for exactly that time instead of until stationary;
    ``settle`` (s) then lets the relaxed pile settle with the floor in place
    under the pile's own dissipative law (these params, event-driven, TC
    model tc = 1e-5 s) before the bottom goes -- a pile compacted under
    gravity, keeping the velocities and spins it has left.  Settling is costly
    (the pile's collision rate grows as it comes to rest: about 5 s of CPU for
    the first 10 ms of the paper's pile, 45 s for the next 10 ms).
    """
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    bad = [k for k in param_overrides if k not in _PARAM_FIELDS]
    if bad:
        raise TypeError(f"falling_pile() got unexpected keyword argument(s) {', '.join(map(repr, bad))}; "
                        f"parameter overrides must be Params fields {_PARAM_FIELDS}")
    n = _positive_int("n", n)
    if not isinstance(thermostat, bool):
        raise TypeError(f"thermostat must be True or False, got {thermostat!r}")
    if t_relax is not None and not (isinstance(t_relax, (int, float, np.floating, np.integer))
                                    and not isinstance(t_relax, bool) and math.isfinite(t_relax) and t_relax > 0):
        raise ValueError(f"t_relax must be a finite number of seconds > 0 or None, got {t_relax!r}")
    if isinstance(settle, bool) or not isinstance(settle, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(settle) and settle >= 0):
        raise ValueError(f"settle must be a finite number of seconds >= 0, got {settle!r}")
    if settle > 0 and not relaxed:
        raise ValueError(f"settle = {settle!r} s needs relaxed=True (it settles the relaxed pile)")
    if not density > 0:
        raise ValueError(f"density must be > 0 kg/m^3, got {density!r}")
    width = width_d * d
    x = hex_lattice(n, width, d=d, delta=delta)
    v = _random_velocities(n, v_rms, seed)
    walls = Walls(left=0.0, right=float(width), bottom=0.0 if bottom else None)
    scene = _spheres(n, d / 2, density, walls, (0.0, -9.81))
    params = Params(**{**PRESETS[preset], **param_overrides})
    omega = np.zeros(n)
    if relaxed:
        key = dict(n=n, seed=int(seed), d=float(d), delta=float(delta), width_d=float(width_d),
                   v_rms=float(v_rms))
        # only non-default protocol choices enter the key: the shipped and cached piles stay valid
        if not thermostat:
            key["thermostat"] = False
        if t_relax is not None:
            key["t_relax"] = float(t_relax)
        if settle > 0:
            key.update(settle=float(settle), density=float(density),
                       law={f: float(getattr(params, f)) for f in _PARAM_FIELDS})
        x, v, omega = _relaxed(key, dataclasses.replace(scene, walls=dataclasses.replace(walls, bottom=0.0)),
                               params, x, v)
    state = State(x=jnp.asarray(x), v=jnp.asarray(v), omega=jnp.asarray(omega), t=0.0)
    return scene, params, state


RELAX_VERSION = 1
"""Version of the relaxation method; part of every cache key (bump it when ``relax`` changes)."""


def relaxed_cache_dir() -> str:
    """Folder of cached relaxed piles: $JAXGRAN_CACHE, else $XDG_CACHE_HOME/jaxgran, else ~/.cache/jaxgran."""
    if os.environ.get("JAXGRAN_CACHE"):
        return os.environ["JAXGRAN_CACHE"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxgran")


def relaxed_file_name(key: dict) -> str:
    """The file name of a relaxed pile: a hash of its key (see ``falling_pile``)."""
    full = json.dumps({**key, "version": RELAX_VERSION}, sort_keys=True)
    return f"falling_pile-{hashlib.sha256(full.encode()).hexdigest()[:16]}.npz"


def _relaxed(key, scene, params, x, v):
    """(x, v, omega) of the relaxed pile for ``key``: shipped, cached, or computed and cached."""
    from . import io, relaxation

    name = relaxed_file_name(key)
    for folder in (_DATA_DIR, relaxed_cache_dir()):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["__meta__"]))
                if meta.get("key") == key and meta.get("version") == RELAX_VERSION:
                    return f["x"], f["v"], (f["omega"] if "omega" in f.files else np.zeros(len(x)))
    state, info = relaxation.relax(scene, State(x=x, v=v, omega=np.zeros(len(x)), t=0.0), v_rms=key["v_rms"],
                                   thermostat=key.get("thermostat", True), duration=key.get("t_relax"),
                                   progress=True)
    if key.get("settle"):
        from . import ed
        state, _ = ed.simulate(scene, params, state, key["settle"], tc=1e-5, record=())
    x, v, omega = np.asarray(state.x, float), np.asarray(state.v, float), np.asarray(state.omega, float)
    meta = dict(key=key, version=RELAX_VERSION, info=info._asdict())
    try:
        with io.atomic_write(os.path.join(relaxed_cache_dir(), name)) as f:
            np.savez(f, x=x, v=v, **({"omega": omega} if key.get("settle") else {}),
                     __meta__=np.array(json.dumps(meta)))
    except OSError as e:  # a read-only home must not stop a simulation
        warnings.warn(f"could not cache the relaxed pile in {relaxed_cache_dir()!r}: {e}", stacklevel=3)
    return x, v, omega


def bouncing_ball(h0: float, eps: float, r: float = 0.5e-3, *, density: float = 2500.0,
                  mu: float = 0.0, beta0: float = -1.0, v0: float = 0.0, g: float = 9.81):
    """One sphere of radius ``r`` above a floor at y = 0: ``(scene, params, state)``.

    ``h0`` is the initial gap (m) between the sphere's lowest point and the floor
    (centre at y = r + h0, x = 0), ``v0`` its initial vertical velocity (m/s,
    positive up), ``eps`` the restitution (particle and wall), gravity (0, -g).
    No side walls.  Reference: the first impact is at
    t1 = (v0 + sqrt(v0^2 + 2 g h0)) / g with speed sqrt(v0^2 + 2 g h0), and each
    rebound returns eps times that speed.
    """
    if not h0 >= 0:
        raise ValueError(f"h0 must be >= 0 m, got {h0!r}")
    scene = _spheres(1, r, density, Walls(bottom=0.0), (0.0, -float(g)))
    params = Params(eps=eps, mu=mu, beta0=beta0)
    state = State(x=jnp.asarray(np.array([[0.0, r + h0]])), v=jnp.asarray(np.array([[0.0, float(v0)]])),
                  omega=jnp.asarray(np.zeros(1)), t=0.0)
    return scene, params, state


def box_gas(n: int, *, d: float = 1e-3, packing: float = 0.3, v_rms: float = 0.1, seed: int = 0,
            eps: float = 1.0, mu: float = 0.0, beta0: float = -1.0, density: float = 2500.0,
            gravity=(0.0, 0.0)):
    """``n`` spheres of diameter ``d`` in a closed square box: ``(scene, params, state)``.

    The box (walls at 0 and L on both axes) has the side L for which the disks
    cover the area fraction ``packing``; the spheres start on a square grid of
    pitch L/ceil(sqrt(n)) (so none overlap for packing < pi/4), with velocities
    as in ``falling_pile`` (zero mean, exact rms ``v_rms``) and zero spin.
    Defaults: elastic, smooth, no gravity -- energy and momentum are conserved,
    which makes it a check of the solver.
    """
    n = _positive_int("n", n)
    if not 0 < packing < math.pi / 4:
        raise ValueError(f"packing must be in (0, pi/4) for a square start grid, got {packing!r}")
    side = math.sqrt(n * math.pi * (d / 2) ** 2 / packing)
    k = math.ceil(math.sqrt(n))
    pitch = side / k
    i = np.arange(n)
    x = np.stack([(i % k + 0.5) * pitch, (i // k + 0.5) * pitch], axis=1)
    v = _random_velocities(n, v_rms, seed)
    walls = Walls(left=0.0, right=side, bottom=0.0, top=side)
    scene = _spheres(n, d / 2, density, walls, tuple(float(c) for c in gravity))
    params = Params(eps=eps, mu=mu, beta0=beta0)
    state = State(x=jnp.asarray(x), v=jnp.asarray(v), omega=jnp.asarray(np.zeros(n)), t=0.0)
    return scene, params, state


def zigzag_column(n: int, *, d: float = 1e-3, width_d: float = 1.5, gap_d: float = 0.0,
                  eps: float = 0.5, mu: float = 0.5, beta0: float = 0.2, mu_wall: float = 0.0,
                  density: float = 2500.0, g: float = 9.81):
    """A column one sphere wide on a floor: ``(scene, params, state)``, at rest.

    ``n`` spheres of diameter ``d`` touch the left and the right wall in turn (walls
    ``width_d`` d apart, 1 < width_d < 2), neighbours ``gap_d`` d apart.  Each
    sphere leans on the one below along a chain at angle theta from the vertical,
    sin theta = width_d - 1, so with frictionless walls the floor carries the whole
    weight and with wall friction mu_wall it tends to ``janssen_floor_force``.
    """
    n = _positive_int("n", n)
    if not 1 < width_d < 2:
        raise ValueError(f"width_d must be in (1, 2) diameters, got {width_d!r}")
    if not gap_d >= 0:
        raise ValueError(f"gap_d must be >= 0 diameters, got {gap_d!r}")
    r, width = d / 2, width_d * d
    s = width - d
    dy = math.sqrt(((1 + gap_d) * d) ** 2 - s * s)
    k = np.arange(n)
    x = np.stack([np.where(k % 2, width - r, r), r + k * dy], 1)
    scene = _spheres(n, r, density, Walls(left=0.0, right=float(width), bottom=0.0), (0.0, -float(g)))
    params = Params(eps=eps, mu=mu, beta0=beta0, mu_wall=mu_wall)
    state = State(x=jnp.asarray(x), v=jnp.asarray(np.zeros((n, 2))), omega=jnp.asarray(np.zeros(n)), t=0.0)
    return scene, params, state


def janssen_floor_force(n: int, width_d: float = 1.5, mu_wall: float = 0.5) -> float:
    """Floor force of a tall ``zigzag_column`` over its weight once wall friction is fully
    mobilised (Janssen's saturation): each sphere's weight m g goes to the walls, and the
    chain carries at most F = m g / (2 mu_w sin theta), whose vertical part is
    m g / (2 mu_w tan theta); over the weight n m g that is 1 / (2 n mu_w tan theta)."""
    s = width_d - 1
    return 1.0 / (2 * n * mu_wall * s / math.sqrt(1 - s * s))


def _spheres(n, r, density, walls, gravity):
    radius = np.full(n, float(r))
    mass = density * 4.0 / 3.0 * math.pi * radius ** 3
    return Scene(radius=jnp.asarray(radius), mass=jnp.asarray(mass), walls=walls, gravity=gravity, q=0.4)


def _random_velocities(n, v_rms, seed):
    """Seeded Gaussian velocities (n, 2), zero mean, rms speed sqrt(<|v|^2>) = v_rms."""
    if not v_rms >= 0:
        raise ValueError(f"v_rms must be >= 0 m/s, got {v_rms!r}")
    if v_rms == 0:
        return np.zeros((n, 2))
    if n < 2:
        raise ValueError(f"v_rms = {v_rms!r} > 0 with zero mean velocity needs n >= 2 particles, got n = {n}")
    v = np.random.default_rng(seed).standard_normal((n, 2))
    v -= v.mean(axis=0)
    return v * (v_rms / math.sqrt(np.mean(np.sum(v * v, axis=1))))


def _positive_int(name, n):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {n!r}")
    if n < 1:
        raise ValueError(f"{name} must be >= 1, got {n}")
    return int(n)

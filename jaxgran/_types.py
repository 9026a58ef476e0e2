"""Scene, parameters, state and solver settings.

Every type is a frozen dataclass registered as a pytree.  The split follows one
rule: what changes the *shape* or the *set of effects* of the compiled program is
static (a pytree meta field, hashed into the jit cache key); what users sweep,
differentiate or integrate is traced (a pytree data field).

Units are SI throughout: metres, kilograms, seconds, radians.  Angular velocity is
about +z, counter-clockwise positive.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp

from ._walls import WALL_NAMES

__all__ = ["Params", "Walls", "Scene", "State", "Solver", "SOLVER_PRESETS", "WALL_NAMES", "pytree_dataclass", "static"]


def pytree_dataclass(cls):
    """Register a dataclass as a pytree: fields made with ``static()`` are meta
    (hashed into the jit cache key), all others are traced data."""
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)




def _pytree_unchecked_unflatten(cls):
    """Register a dataclass of data fields only whose unflattening skips ``__init__``.

    JAX rebuilds such objects from tracers, cotangents (``grad`` of a loss in
    ``Params``), ``in_axes`` and shape structs; only a user's construction checks.
    """
    names = tuple(f.name for f in dataclasses.fields(cls))

    def unflatten(_, leaves):
        obj = object.__new__(cls)
        for name, leaf in zip(names, leaves):
            object.__setattr__(obj, name, leaf)
        return obj

    jax.tree_util.register_pytree_with_keys(
        cls, lambda o: ([(jax.tree_util.GetAttrKey(n), getattr(o, n)) for n in names], None), unflatten,
        flatten_func=lambda o: ([getattr(o, n) for n in names], None))
    return cls


def static(**kw):
    """A dataclass field that is static (pytree meta) in ``pytree_dataclass``."""
    return dataclasses.field(metadata={"static": True}, **kw)


@_pytree_unchecked_unflatten
@dataclasses.dataclass(frozen=True)
class Params:
    """The paper's three-parameter impulse law, for particle and wall contacts.

    eps, eps_wall:     normal restitution, in [0, 1].
    mu, mu_wall:       Coulomb friction coefficient, >= 0.
    beta0, beta0_wall: maximum tangential restitution, in [-1, 1]
                       (-1: smooth, +1: perfectly rough and elastic).

    Every field is a traced leaf: a Python float, a scalar array, or a batched
    array (for ``jax.vmap`` sweeps).  Wall values default to the particle ones.
    Concrete values out of range raise ValueError at construction; tracers
    (and JAX's own rebuilding of a Params, e.g. gradients) are not checked.
    """

    eps: Any = 1.0
    mu: Any = 0.0
    beta0: Any = -1.0
    eps_wall: Any = None
    mu_wall: Any = None
    beta0_wall: Any = None

    def __post_init__(self):
        # Runs on user construction only: pytree unflattening skips __init__.
        for f in ("eps", "mu", "beta0"):
            if getattr(self, f + "_wall") is None:
                object.__setattr__(self, f + "_wall", getattr(self, f))
        from ._validate import check_params_values
        check_params_values(self)

    def replace(self, **kw) -> "Params":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Walls:
    """Flat, axis-aligned walls; positions in metres, ``None`` means absent.

    ``left``/``right`` are the vertical lines x = const, ``bottom``/``top`` the
    horizontal lines y = const.  Static: a scene without walls compiles no wall
    contacts, and removing the bottom compiles a new (smaller) program.
    """

    left: Optional[float] = static(default=None)
    right: Optional[float] = static(default=None)
    bottom: Optional[float] = static(default=None)
    top: Optional[float] = static(default=None)

    def present(self) -> tuple[str, ...]:
        """Names of the walls that exist, in the fixed order left, right, bottom, top."""
        return tuple(w for w in WALL_NAMES if getattr(self, w) is not None)

    def replace(self, **kw) -> "Walls":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Scene:
    """What is simulated: particle sizes and masses, walls, gravity, inertia factor.

    radius, mass: arrays of shape (N,), metres and kilograms (traced).
    walls:        ``Walls`` (static).
    gravity:      acceleration vector in m/s^2, any direction (static tuple).
    q:            moment of inertia factor, I = q m r^2 (2/5 solid spheres, the
                  paper's case; 1/2 disks) (static).
    """

    radius: Any
    mass: Any
    walls: Walls = static(default=Walls())
    gravity: tuple = static(default=(0.0, -9.81))
    q: float = static(default=0.4)

    def __post_init__(self):
        # Normalise the static fields so that equal scenes hash equally.
        g = self.gravity
        if not (isinstance(g, tuple) and all(type(c) is float for c in g)):
            try:
                g = tuple(float(c) for c in g)
            except TypeError as e:  # pragma: no cover - message only
                raise TypeError(f"Scene.gravity must be a 2-vector of floats, got {g!r}") from e
            object.__setattr__(self, "gravity", g)
        if not isinstance(self.q, float):
            object.__setattr__(self, "q", float(self.q))

    @property
    def n(self) -> int:
        return int(jnp.shape(self.radius)[0])

    def replace(self, **kw) -> "Scene":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """The dynamical state.

    x:        positions, (N, 2), m.
    v:        velocities, (N, 2), m/s.
    omega:    angular velocities about +z, (N,), rad/s, counter-clockwise positive.
    t:        time, s.
    contacts: the contact cache of the CD solver (neighbour list, colouring and
              warm-start impulses), or ``None``; ``jaxgran.simulate`` and
              ``jaxgran.step`` fill it in.  Other engines ignore it.
    """

    x: Any
    v: Any
    omega: Any
    t: Any = 0.0
    contacts: Any = None

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Solver:
    """Settings of the contact-dynamics solver (all static).

    dt:       the fixed time step, s.
    sweeps:   Gauss-Seidel sweeps per step (the cap when ``tol`` > 0).
    tol:      stop sweeping when the largest velocity correction of a sweep,
              over all contacts, is below ``tol`` (m/s); 0 runs every sweep.
              A converged step costs only the sweeps it did.  Derivatives: forward
              mode works with either kernel; reverse mode (``jax.grad``) replays the
              sweeps done with ``kernel="numba"``, while the vectorised sweeps'
              ``while_loop`` (``kernel="xla"``) cannot be reversed -- there
              differentiate with ``tol`` = 0.
    skin:     neighbour-list margin in metres; ``None`` means 0.2 of the largest
              diameter.  The list is rebuilt when the particles have moved
              skin/2 relative to each other (less the mean displacement).
    friction: whether tangential impulses and rotation are compiled in.  ``None``
              infers it from concrete ``Params`` (off when mu = mu_wall = 0 or
              beta0 = beta0_wall = -1 everywhere); under ``jit``/``vmap``/``grad``
              traced parameters cannot be inspected, so ``None`` means on.
    overlap_relax: fraction of an overlap removed per step by the position
              (split-impulse) correction, in (0, 1].  It moves positions only, so
              it injects no kinetic energy.
    accelerate: Nesterov-extrapolated sweeps (accelerated projected Gauss-Seidel):
              after sweep k the impulses move on by k/(k+3) of their last change,
              projected back onto the Coulomb cone; the last sweep is plain.  Plain
              sweeps spread a pile's weight like diffusion, in O(H^2) sweeps for H
              layers; these take O(H).  Use it for tall piles: a 1000-high column
              holds its weight at 60 sweeps with it and sinks without it.
    max_neighbors, max_per_cell, max_colors: capacities of the contact buffers;
              ``None`` sizes them from the initial configuration with headroom.
              Overflow is flagged in ``info`` and handled by ``simulate``.
    colouring: how the contacts are coloured (each colour is one pass of every
              sweep): "greedy" (parallel greedy rounds: 9 colours on the paper's
              pile), "lattice" (rounds that prefer each edge's lattice direction
              and parity, then Kempe-chain swaps towards the lower bound: 6 there;
              its neighbour-list rebuild compiles about 1.5 s longer), or ``None``:
              "lattice" for a hexagonal packing of at least 1000 spheres, else
              "greedy".  Decided when the contact buffers are sized.
    compact:  capacity of the solve over the particles that take part in a step
              (a contact in its solve), as a fraction of all particles, in (0, 1]:
              when they fit, the sweeps run over them alone (on the paper's fall
              about half the particles take part, and a sweep costs half); when they
              do not, or the small system missed a contact (checked at the end of
              the step), the step is solved again, then dense, so no contact is
              skipped (``jaxgran._active``).  1 always solves dense; ``None``: 0.4
              for at least 1000 particles and 10 sweeps, else 1 (with fewer sweeps
              its 2 s longer compilation does not pay).
              Under ``jax.vmap`` both branches run, and under ``jax.grad`` the
              branches cost more than the small system saves: vmapped or
              reverse-differentiated runs should set 1 (``sweep`` and ``sensitivity``
              do).  Not used by the "numba" kernel, which lists the contacts itself.
    kernel:   what runs the sweeps: "xla" (the colour passes, vectorised over the
              particles: any device, every transform) or "numba" (one compiled loop
              over the contacts that can take an impulse, in the same colour order,
              called by XLA inside the compiled step; CPU only).  Both give the same
              impulses to round-off.  Through "numba", forward-mode derivatives are
              the vectorised sweeps' JVP and reverse mode runs the reverse sweeps
              over the same contacts (``jaxgran._adjoint``); they agree to
              round-off.  ``None``: "numba" on a CPU backend unless ``accelerate``,
              else "xla" (``jaxgran._native``).
    """

    dt: float = static(default=1e-5)
    sweeps: int = static(default=20)
    tol: float = static(default=0.0)
    skin: Optional[float] = static(default=None)
    friction: Optional[bool] = static(default=None)
    overlap_relax: float = static(default=0.2)
    accelerate: bool = static(default=False)
    max_neighbors: Optional[int] = static(default=None)
    max_per_cell: Optional[int] = static(default=None)
    max_colors: Optional[int] = static(default=None)
    colouring: Optional[str] = static(default=None)
    compact: Optional[float] = static(default=None)
    kernel: Optional[str] = static(default=None)

    def __post_init__(self):
        for name, typ in (("dt", float), ("tol", float), ("overlap_relax", float)):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise TypeError(f"Solver.{name} must be a number, got {val!r}")
            if not math.isfinite(val):
                raise ValueError(f"Solver.{name} must be finite, got {val!r}")
            object.__setattr__(self, name, typ(val))
        if self.dt <= 0:
            raise ValueError(f"Solver.dt must be > 0 s, got {self.dt!r}")
        if isinstance(self.sweeps, bool) or not isinstance(self.sweeps, int):
            raise TypeError(f"Solver.sweeps must be an int, got {self.sweeps!r}")
        if self.sweeps < 1:
            raise ValueError(f"Solver.sweeps must be >= 1, got {self.sweeps!r}")
        if self.tol < 0:
            raise ValueError(f"Solver.tol must be >= 0 m/s, got {self.tol!r}")
        if not 0 < self.overlap_relax <= 1:
            raise ValueError(f"Solver.overlap_relax must be in (0, 1], got {self.overlap_relax!r}")
        if self.skin is not None:
            if not isinstance(self.skin, (int, float)) or not self.skin > 0:
                raise ValueError(f"Solver.skin must be > 0 m or None, got {self.skin!r}")
            object.__setattr__(self, "skin", float(self.skin))
        for name in ("max_neighbors", "max_per_cell", "max_colors"):
            val = getattr(self, name)
            if val is not None and (isinstance(val, bool) or not isinstance(val, int) or val < 1):
                raise ValueError(f"Solver.{name} must be a positive int or None, got {val!r}")
        if not isinstance(self.accelerate, bool):
            raise TypeError(f"Solver.accelerate must be True or False, got {self.accelerate!r}")
        if self.colouring is not None and self.colouring not in COLOURINGS:
            raise ValueError(f"Solver.colouring must be one of {COLOURINGS} or None, got {self.colouring!r}")
        if self.compact is not None:
            if isinstance(self.compact, bool) or not isinstance(self.compact, (int, float)):
                raise TypeError(f"Solver.compact must be a number in (0, 1] or None, got {self.compact!r}")
            if not 0 < self.compact <= 1:
                raise ValueError(f"Solver.compact must be in (0, 1] or None, got {self.compact!r}")
            object.__setattr__(self, "compact", float(self.compact))
        if self.kernel is not None and self.kernel not in KERNELS:
            raise ValueError(f"Solver.kernel must be one of {KERNELS} or None, got {self.kernel!r}")
        if self.kernel == "numba" and self.accelerate:
            raise ValueError("Solver.kernel='numba' has no Nesterov acceleration: with accelerate=True "
                             "use kernel='xla' or None")
        if self.friction is not None and not isinstance(self.friction, bool):
            raise TypeError(f"Solver.friction must be True, False or None, got {self.friction!r}")

    def replace(self, **kw) -> "Solver":
        return dataclasses.replace(self, **kw)

    @classmethod
    def preset(cls, name: str, **overrides) -> "Solver":
        """A ``Solver`` chosen from the accuracy chart (``jaxgran accuracy``, docs/accuracy.md):
        "quick" (pile errors below about 3 ED seed spreads), "paper" (below 1: as good as
        another ED seed) or "reference" (converged); ``overrides`` replace any field."""
        if name not in SOLVER_PRESETS:
            raise ValueError(f"unknown Solver preset {name!r}; the presets are {sorted(SOLVER_PRESETS)}")
        return cls(**{**SOLVER_PRESETS[name], **overrides})


KERNELS = ("xla", "numba")
"""The sweep kernels ``Solver.kernel`` names (``_native``)."""

COLOURINGS = ("greedy", "lattice")
"""The contact colourings ``Solver.colouring`` names (``_contacts._structure``)."""

# Points of the accuracy chart (docs/accuracy.md: 1562 spheres, 0.1 s, seeds 0-2, ED at tc 1e-8 s),
# kept at tol = 0 so that reverse-mode gradients can use them: "paper" = the cheapest point whose
# every pile error lies within ED's spread (below what ED scores against itself, accuracy.threshold)
# in both presets: 5 sweeps at dt 2e-5 s (scores 1.1 in (a), 0.995 in (b); 14-16 s); "quick" = the
# cheapest point scoring below 3 in both, 5 sweeps at dt 5e-5 s (1.86 / 1.91; 8 s); "reference" =
# past the finest dt, with 50 sweeps.  The slow test in tests/test_accuracy.py checks "paper" on a
# reduced pile.
SOLVER_PRESETS = {
    "quick": dict(dt=5e-5, sweeps=5),
    "paper": dict(dt=2e-5, sweeps=5),
    "reference": dict(dt=5e-6, sweeps=50),
}

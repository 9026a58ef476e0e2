"""The Gauss-Seidel sweeps as one compiled loop over the listed contacts (CPU).

``gauss_seidel`` here takes the arguments of ``_solver.gauss_seidel`` and returns the
same ``Solution``, computed by a numba kernel that XLA calls through its FFI inside the
compiled step: no host round trip, no Python per step.  The kernel first lists the slots
that can take an impulse (``near``: a candidate of the overlap correction; ``valid``
ones also of the velocity solve), each pair once, and then sweeps only them, colour by
colour in the order of the vectorised passes.  Within a colour the slots form a matching,
so visiting its pairs one after another is the same update as the vectorised pass, which
moves every particle at once: the two solvers agree to round-off (the tests compare them).
A sweep thus costs the listed contacts, not the colours x particles slots of the dense
layout (docs/performance.md, session 13: 20 sweeps of a step of the paper's fall in 0.5 ms,
against 3.3 ms for the dense vectorised passes).

Transformations: under ``jax.vmap`` the kernel loops over the members (``broadcast_all``,
one call for the batch); any derivative (``jvp``, ``grad``) is taken through the
vectorised sweeps of ``_solver`` (a ``custom_jvp`` whose rule is their JVP), so a
differentiated run solves with those and is exactly what it was before this kernel.
Nesterov acceleration (``Solver.accelerate``) is not in the kernel: ``kernel_for`` picks
the vectorised sweeps then.
"""

from __future__ import annotations

import ctypes
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

from ._law import inv_mass
from ._solver import Solution, gauss_seidel as _xla_gauss_seidel

__all__ = ["gauss_seidel", "kernel_for"]


def kernel_for(solver) -> str:
    """The kernel a run with ``solver`` uses: ``Solver.kernel``, or for ``None`` the
    numba loop on a CPU backend without ``accelerate``, else the vectorised passes."""
    backend = jax.default_backend()
    if solver.kernel == "numba" and backend != "cpu":
        raise ValueError(f"Solver.kernel='numba' runs on CPU only, and JAX's default backend is {backend!r}: "
                         "use kernel='xla' or None")
    if solver.kernel is not None:
        return solver.kernel
    if solver.accelerate or backend != "cpu":
        return "xla"
    return "numba"


_LOCK = threading.Lock()
_HANDLERS: dict = {}


def _target(dtype) -> str:
    """The FFI target for arrays of ``dtype``, registered on first use (at trace time, so
    before any program that calls it is compiled or loaded from JAX's cache): numba
    compiles the loop for that precision (about 20 s) or loads it from its cache (0.6 s),
    only for runs that use it."""
    name = jnp.dtype(dtype).name
    with _LOCK:
        if name not in _HANDLERS:
            from . import _loop
            handler = _loop.make_handler(name)
            jax.ffi.register_ffi_target(f"jaxgran_gauss_seidel_{name}",
                                        jax.ffi.pycapsule(ctypes.c_void_p(handler.address)), platform="cpu")
            _HANDLERS[name] = handler        # keeps the compiled code alive
    return f"jaxgran_gauss_seidel_{name}"


def gauss_seidel(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction, relax, dt):
    """``_solver.gauss_seidel`` (without ``accelerate``) by the compiled loop; same
    arguments and ``Solution`` (``swept``: the particles with a listed contact)."""
    return _solve(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, float(tol), bool(friction),
                  float(relax), float(dt))


@functools.partial(jax.custom_jvp, nondiff_argnums=(9, 10, 11, 12, 13))
def _solve(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction, relax, dt):
    # the FFI call's operands and results, in the order ``_loop._run`` reads them
    dtype = vel.dtype
    n_p = vel.shape[0]
    inv_m = inv_mass(mass)
    inv_i = inv_m / (q * radius * radius)
    pn, pt, wall_pn, wall_pt = warm
    if walls is None:
        none = jnp.zeros((0, n_p), dtype)
        flags = jnp.zeros((0, n_p), jnp.bool_)
        w = dict(valid=flags, near=flags, n=jnp.zeros((0, n_p, 2), dtype), gap=none, inv_mn=none, inv_mt=none,
                 target_n=none, target_t=none, impact=flags, tau=none, un0=none)
        w_pn, w_pt = none, none
    else:
        w = walls._asdict()
        w_pn, w_pt = wall_pn, wall_pt
    c = pairs
    flag = lambda a: a if a.dtype == jnp.bool_ else a.astype(jnp.bool_)   # PRED: one byte, read as uint8
    consts = jnp.array([0.0, 0.5 * dt, dt, relax, tol, np.inf, 1 / dt], dtype)
    ints = jnp.array([sweeps, int(friction)], jnp.int32)
    scalar = lambda a: jnp.asarray(a, dtype).reshape(())
    args = (vel, omg, pn, pt, w_pn, w_pt, c.partner.astype(jnp.int32), flag(c.valid), flag(c.near), c.n, c.gap,
            radius.astype(dtype), c.inv_mn, c.inv_mt, c.target_n, c.target_t, flag(c.impact), c.tau, c.un0,
            flag(w["valid"]), flag(w["near"]), w["n"], w["gap"], w["inv_mn"], w["inv_mt"], w["target_n"],
            w["target_t"], flag(w["impact"]), w["tau"], w["un0"],
            inv_m.astype(dtype), inv_i.astype(dtype), scalar(params.mu), scalar(params.mu_wall), consts, ints)
    shape = lambda a, dt_=dtype: jax.ShapeDtypeStruct(a.shape, dt_)
    out = (shape(vel), shape(omg), shape(vel), shape(pn), shape(pt), shape(w_pn), shape(w_pt),
           jax.ShapeDtypeStruct((), dtype), jax.ShapeDtypeStruct((), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32))
    v, om, vs, pn, pt, w_pn, w_pt, res, k, swept = jax.ffi.ffi_call(_target(dtype), out,
                                                                    vmap_method="broadcast_all")(*args)
    if walls is None:
        w_pn, w_pt = wall_pn, wall_pt
    return Solution(v, om, vs, (pn, pt, w_pn, w_pt), res, k, swept)


@_solve.defjvp
def _solve_jvp(sweeps, tol, friction, relax, dt, primals, tangents):
    # derivatives through the vectorised sweeps: the same Gauss-Seidel, differentiable
    def xla(vel, omg, pairs, walls, warm, params, mass, radius, q):
        return _xla_gauss_seidel(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction,
                                 relax, dt)
    return jax.jvp(xla, primals, tangents)

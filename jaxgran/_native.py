"""The Gauss-Seidel sweeps as one compiled loop over the listed contacts (CPU).

``gauss_seidel_at`` takes the step's neighbour list, positions, start and free velocities,
spins and warm start, and returns the ``Solution`` of ``_solver.gauss_seidel`` with the
impacts' shift (``_solver.impact_shift``), computed by a numba kernel that XLA calls
through its FFI inside the compiled step: no host round trip, no Python per step, and
nothing computed over every slot that only the listed ones need.  The kernel lists the
pairs that can take an impulse (every candidate of the overlap correction; those of the
velocity solve too), each pair once, computing its slot as ``_solver.pair_contacts`` would
(session 21: the slots' dense layout was most of a step of the fall), applies the warm
start (session 16) and sweeps only them, colour by colour in the order of the vectorised
passes.  Within a colour the slots form a matching, so visiting its pairs one after
another is the same update as the vectorised pass, which moves every particle at once:
the two solvers agree to round-off (the tests compare them).  A sweep thus costs the
listed contacts, not the colours x particles slots of the dense layout
(docs/performance.md, sessions 13, 16, 20 and 21).

Transformations: under ``jax.vmap`` one call takes the whole batch, and its members run on
numba's threads, one per core (``member_threads``: where numba's threading layer lets
several threads call it; ``JAXGRAN_MEMBER_THREADS=0`` keeps them on one thread): on one CPU
device a vmapped batch thus uses every core in the sweeps, the largest part of its step.
Derivatives: the loop is a ``custom_jvp`` whose tangent map is a primitive (``_tangent_p``)
over the same operands, linear in their tangents.  Forward mode evaluates it by the
tangent sweeps (``_tangents``), which replay the step's loop from the positions (so they
take its decisions exactly), take the listed slots' tangents in closed form and carry
each update's tangent forwards; reverse mode transposes it into the reverse sweeps
(``_adjoint``), which replay the loop, walk it backwards and pass the slots' cotangents
to the positions and velocities: each one more compiled loop over the same listed
contacts, with nothing stored or computed over the dense slots (docs/performance.md,
sessions 14, 19 and 22), and ``tol`` > 0 can be differentiated either way: the sweeps
done are replayed.
Nesterov acceleration (``Solver.accelerate``) is not in the kernel: ``kernel_for`` picks
the vectorised sweeps then.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import tempfile
import threading

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
from jax.interpreters import ad, batching, mlir

from jax.custom_derivatives import SymbolicZero

from ._solver import Contacts, Solution, inverse_masses

__all__ = ["gauss_seidel_at", "kernel_for", "registered"]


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


def registered(kind, dtype) -> str:
    """The FFI target of ``kind`` ("gauss_seidel": the sweeps, ``_loop``; "vjp": the
    reverse sweeps, ``_adjoint``; "jvp": the tangent sweeps, ``_tangents``; "build": the
    neighbour list's, ``_build``; with "_threads" appended, the handlers of batched calls
    of the first three, whose members share numba's threads) for arrays of ``dtype``, registered on first use (at
    trace time, so before any program that calls it is compiled or loaded from JAX's
    cache): numba compiles it for that precision (about 30 s; a "_threads" one 30-60 s)
    or loads it from its cache (0.6 s), only for runs that use it."""
    name = f"jaxgran_{kind}_{jnp.dtype(dtype).name}"
    with _LOCK:
        if name not in _HANDLERS:
            base, threads = kind.removesuffix("_threads"), kind.endswith("_threads")
            if base == "vjp":
                from . import _adjoint as module
            elif base == "jvp":
                from . import _tangents as module
            elif base == "build":
                from . import _build as module
            else:
                from . import _loop as module
            with _compiling(name):
                handler = (module.make_handler(jnp.dtype(dtype).name, threads=True) if threads
                           else module.make_handler(jnp.dtype(dtype).name))
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(ctypes.c_void_p(handler.address)), platform="cpu")
            _HANDLERS[name] = handler        # keeps the compiled code alive
    return name


@contextlib.contextmanager
def _compiling(name):
    """Holds a lock file while numba compiles or loads ``name``: another process that
    needs the same kernel meanwhile (pytest's workers, a process pool) waits and then
    loads it from numba's cache instead of compiling it a second time."""
    try:
        import fcntl
        lock = open(os.path.join(tempfile.gettempdir(), f"{name}.lock"), "a")
    except (ImportError, OSError):        # no POSIX locks here: each process compiles its own
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


_target = functools.partial(registered, "gauss_seidel")


@functools.cache
def member_threads() -> bool:
    """Whether batched calls run their members on numba's threads (``_loop.threads_safe``)."""
    from ._loop import threads_safe
    return threads_safe()


def _batched_target(kind, dtype) -> str:
    return registered(kind + "_threads" if member_threads() else kind, dtype)


def gauss_seidel_at(vel, omg, partner, x, x_lo, v, walls, warm, params, mass, radius, q, sweeps, tol, friction, relax,
                    dt, v_rest):
    """``_solver.gauss_seidel`` from the pairs' positions instead of their slots: the loop computes
    the geometry of each listed pair itself, once (``_loop.solve_at``), as
    ``_solver.pair_contacts(cache, x, v, omg, radius, mass, q, params, dt, v_rest)`` would
    for every slot, so that no step spends anything on the slots' dense layout.
    ``partner``: the cache's (C, N) pair slots, ``x_lo`` the low-order part of ``x``
    (or None), ``v`` the start velocities (``vel`` the free ones), ``warm`` the cache's
    pair impulses and the walls' warm start.  Returns (``Solution``, the pairs' impact
    flags (C, N), the largest overlap of a candidate pair, m).  Derivatives: the tangent
    and reverse sweeps over the same listed pairs, with the slots' own in closed form
    (``_tangents.slots_dot``, that of ``_solver.pair_slots_jvp``)."""
    dtype = vel.dtype
    static = (int(sweeps), float(tol), bool(friction), float(relax), float(dt), float(v_rest), float(q))
    x_lo = jnp.zeros_like(x) if x_lo is None else x_lo
    floats = (vel, omg, warm[0], warm[1], x, x_lo, v, radius, mass, params.eps, params.beta0)
    floats = tuple(jnp.asarray(a, dtype) for a in floats)
    walls_, empty = _walls_or_empty(walls, vel)
    w_pn, w_pt = (warm[2], warm[3]) if walls is not None else (empty, empty)
    out = _kernel_at(static, floats, walls_, w_pn, w_pt, jnp.asarray(params.mu, dtype),
                     jnp.asarray(params.mu_wall, dtype), partner.astype(jnp.int32))
    v_, om, vs, pn, pt, w_pn, w_pt, res, k, swept, shift, impact, overlap = out
    if walls is None:
        w_pn, w_pt = warm[2], warm[3]
    return Solution(v_, om, vs, (pn, pt, w_pn, w_pt), res, k, swept, shift), impact != 0, overlap


def _walls_or_empty(walls, vel):
    """(wall slots, their warm start's shape): a scene without walls gets empty ones."""
    if walls is not None:
        return walls, None
    n_p, dtype = vel.shape[0], vel.dtype
    none = jnp.zeros((0, n_p), dtype)
    flags = jnp.zeros((0, n_p), jnp.bool_)
    return Contacts(flags, flags, flags, jnp.zeros((0, n_p, 2), dtype), none, none, none, none, none, none, none,
                    flags, none, none), none


AT_FLOATS = (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 19, 20, 21, 22, 23, 24, 26, 27)
"""The operands of the step's call (``_at_operands``) that carry derivatives, in its
order: vel, omega, pn0, pt0, wall_pn, wall_pt, x, x_lo, v, radius, 1/m, 1/I, eps, beta0,
mu, mu_wall, and the walls' n, gap, W_n, W_t, targets, tau and u_n0."""


def _at_operands(static, floats, walls, w_pn, w_pt, mu, mu_w, partner):
    """``gauss_seidel_at``'s call operands in ``_loop.at_operands``' order (``N_ARGS_AT``)."""
    vel, omg, pn0, pt0, x, x_lo, v, radius, mass, eps, beta0 = floats
    sweeps, tol, friction, relax, dt, v_rest, q = static
    dtype = vel.dtype
    inv_m, inv_i = inverse_masses(mass, radius, q)
    flag = lambda a: a if a.dtype == jnp.bool_ else a.astype(jnp.bool_)
    fl = lambda a: jnp.asarray(a, dtype)
    w = walls
    consts = jnp.array([0.0, 0.5 * dt, dt, relax, tol, np.inf, 1 / dt, 0.5, 1.0], dtype)
    ints = jnp.array([sweeps, int(friction)], jnp.int32)
    geo = jnp.array([v_rest, 1 + 1 / q], dtype)
    return (vel, omg, pn0, pt0, fl(w_pn), fl(w_pt), partner, x, x_lo, v, radius, fl(inv_m), fl(inv_i), fl(eps),
            fl(beta0), fl(mu), fl(mu_w), flag(w.valid), flag(w.near), fl(w.n), fl(w.gap), fl(w.inv_mn), fl(w.inv_mt),
            fl(w.target_n), fl(w.target_t), flag(w.impact), fl(w.tau), fl(w.un0), consts, ints, geo)


def _at_results(ops):
    """The shapes of ``gauss_seidel_at``'s call results (``N_RETS_AT``)."""
    vel, omg, pn0, _, walls_pn = ops[:5]
    shape = lambda s, d=vel.dtype: jax.ShapeDtypeStruct(s, d)
    return (shape(vel.shape), shape(omg.shape), shape(vel.shape), shape(pn0.shape), shape(pn0.shape),
            shape(walls_pn.shape), shape(walls_pn.shape), shape(()), shape((), jnp.int32), shape((), jnp.int32),
            shape(vel.shape), shape(pn0.shape, jnp.uint8), shape(()))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _kernel_at(static, floats, walls, w_pn, w_pt, mu, mu_w, partner):
    ops = _at_operands(static, floats, walls, w_pn, w_pt, mu, mu_w, partner)
    return _call(_at_results(ops), *ops)


@functools.partial(_kernel_at.defjvp, symbolic_zeros=True)
def _kernel_at_jvp(static, primals, tangents):
    """The primal from the loop, and its tangent map (``_tangent_p``) over the same
    operands: the derivative loops replay the step's loop from the positions
    (``_loop.replay_at``), so that they take its decisions exactly, with the listed
    slots' tangents in closed form (``_tangents.slots_dot``)."""
    floats, walls, w_pn, w_pt, mu, mu_w, _ = primals
    dfl, dwalls, dw_pn, dw_pt, dmu, dmu_w = tangents[:6]
    ops = _at_operands(static, *primals)
    out = _call(_at_results(ops), *ops)
    zero = lambda t, like: jnp.zeros_like(like) if isinstance(t, SymbolicZero) else t
    dvel, domg, dpn0, dpt0, dx, dlo, dv, drad, dmass, deps, dbeta0 = (zero(t, f) for t, f in zip(dfl, floats))
    mass, radius, q = floats[8], floats[7], static[6]
    dinv = jax.jvp(lambda m, r: inverse_masses(m, r, q), (mass, radius), (dmass, drad))[1]
    wall_zero = lambda t, like: zero(t, like) if jnp.issubdtype(like.dtype, jnp.inexact) else None
    dw = jax.tree_util.tree_map(wall_zero, dwalls, walls, is_leaf=lambda t: isinstance(t, SymbolicZero))
    # in ``AT_FLOATS``' order (without friction the loops take no tangential warm start)
    dk = (dvel, domg, dpn0, dpt0, zero(dw_pn, w_pn), zero(dw_pt, w_pt), dx, dlo, dv, drad) + dinv + (
        deps, dbeta0, zero(dmu, mu), zero(dmu_w, mu_w), dw.n, dw.gap, dw.inv_mn, dw.inv_mt, dw.target_n, dw.target_t,
        dw.tau, dw.un0)
    dk = tuple(jnp.broadcast_to(jnp.asarray(d, ops[k].dtype), ops[k].shape)
               for d, k in zip(dk, AT_FLOATS, strict=True))
    d = _tangent_p.bind(*ops, *dk, lead=0)
    res, k, swept = out[7:10]
    int_zero = lambda a: np.zeros(np.shape(a), jax.dtypes.float0)
    return out, tuple(d[:7]) + (jnp.zeros_like(res), int_zero(k), int_zero(swept), d[7], int_zero(out[11]),
                                jnp.zeros_like(out[12]))


def _call(out, *ops):
    """The sweeps' FFI call; under ``vmap`` the batched handler (``_batched_target``)."""
    dtype = ops[0].dtype

    @jax.custom_batching.custom_vmap
    def call(*ops):
        return tuple(jax.ffi.ffi_call(_target(dtype), out, vmap_method="broadcast_all")(*ops))

    @call.def_vmap
    def _batched(size, batched, *ops):
        ops = [a if b else jnp.broadcast_to(a, (size,) + a.shape) for a, b in zip(ops, batched)]
        shapes = tuple(jax.ShapeDtypeStruct((size,) + o.shape, o.dtype) for o in out)
        res = jax.ffi.ffi_call(_batched_target("gauss_seidel", dtype), shapes, vmap_method="broadcast_all")(*ops)
        return tuple(res), (True,) * len(out)
    return call(*ops)


# The tangent map of the sweeps, a primitive linear in its last operands (the tangents of the
# step's call's floating operands ``AT_FLOATS``): evaluated by the tangent sweeps of
# ``_tangents`` (forward mode), transposed by the reverse sweeps of ``_adjoint`` (reverse
# mode).  ``lead``: leading batch axes.
_tangent_p = jax.extend.core.Primitive("jaxgran_gauss_seidel_tangent")
_tangent_p.multiple_results = True


def _derivative_call(kind, out, ops, lead):
    """The FFI call of the tangent ("jvp") or reverse ("vjp") sweeps: the step's call's
    operands, then the tangents or cotangents; the batched handler when ``lead``."""
    dtype = ops[0].dtype
    target = _batched_target(kind, dtype) if lead else registered(kind, dtype)
    return jax.ffi.ffi_call(target, out, vmap_method="broadcast_all")(*ops)


def _tangent(*ops, lead):
    out = tuple(jax.ShapeDtypeStruct(a.shape, a.dtype) for a in _tangent_abstract(*ops, lead=lead))
    return list(_derivative_call("jvp", out, ops, lead))


def _tangent_abstract(*ops, lead):
    vel, omg, pn, pt, w_pn, w_pt = ops[:6]
    return [jax.core.ShapedArray(a.shape, a.dtype) for a in (vel, omg, vel, pn, pt, w_pn, w_pt, vel)]


def _tangent_transpose(cts, *ops, lead):
    cts = [ad.instantiate_zeros(ct) for ct in cts]
    out = tuple(jax.ShapeDtypeStruct(ops[k].shape, ops[k].dtype) for k in AT_FLOATS)
    n_ops = len(ops) - len(AT_FLOATS)
    grads = _derivative_call("vjp", out, ops[:n_ops] + tuple(cts), lead)
    return [None] * n_ops + list(grads)


def _tangent_batch(ops, dims, *, lead):
    size = next(a.shape[d] for a, d in zip(ops, dims) if d is not batching.not_mapped)
    ops = [jnp.broadcast_to(a, (size,) + a.shape) if d is batching.not_mapped else jnp.moveaxis(a, d, 0)
           for a, d in zip(ops, dims)]
    out = _tangent_p.bind(*ops, lead=lead + 1)
    return out, [0] * len(out)


_tangent_p.def_impl(_tangent)
_tangent_p.def_abstract_eval(_tangent_abstract)
mlir.register_lowering(_tangent_p, mlir.lower_fun(_tangent, multiple_results=True))
ad.primitive_transposes[_tangent_p] = _tangent_transpose
batching.primitive_batchers[_tangent_p] = _tangent_batch

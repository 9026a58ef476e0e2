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
Derivatives: the loop is a ``custom_jvp`` whose tangent map is a primitive (``_tangent_p``),
linear in the tangents, over the slots the loop computed (it writes them out when
differentiated) and the slots' closed-form tangents.  Forward mode evaluates it by the tangent sweeps (``_tangents``),
which replay the step's sweeps and carry each update's tangent forwards; reverse mode
transposes it into the reverse sweeps (``_adjoint``), which replay them and walk them
backwards: each one more compiled loop over the same listed contacts, not the dense
passes' derivatives (docs/performance.md, sessions 14 and 19), and ``tol`` > 0 can be
differentiated either way: the sweeps done are replayed.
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
import types

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
from jax.interpreters import ad, batching, mlir

from jax.custom_derivatives import SymbolicZero

from ._solver import Contacts, Solution, compensated, inverse_masses, pair_slots_jvp

__all__ = ["gauss_seidel_at", "kernel_operands", "kernel_for", "registered"]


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
    flags (C, N), the largest overlap of a candidate pair, m).  Derivatives: the loop's
    tangent map from these slots, and the slots' own in closed form
    (``_solver.pair_slots_jvp``)."""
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


def _at_operands(static, geometry, floats, walls, w_pn, w_pt, mu, mu_w, partner):
    """``gauss_seidel_at``'s call operands in ``_loop._listed_at``'s order (``N_ARGS_AT``)."""
    vel, omg, pn0, pt0, x, x_lo, v, radius, mass, eps, beta0 = floats
    sweeps, tol, friction, relax, dt, v_rest, q = static
    dtype = vel.dtype
    inv_m, inv_i = inverse_masses(mass, radius, q)
    flag = lambda a: a if a.dtype == jnp.bool_ else a.astype(jnp.bool_)
    fl = lambda a: jnp.asarray(a, dtype)
    w = walls
    consts = jnp.array([0.0, 0.5 * dt, dt, relax, tol, np.inf, 1 / dt, 0.5, 1.0], dtype)
    ints = jnp.array([sweeps, int(friction), int(geometry)], jnp.int32)
    geo = jnp.array([v_rest, 1 + 1 / q], dtype)
    return (vel, omg, pn0, pt0, fl(w_pn), fl(w_pt), partner, x, x_lo, v, radius, fl(inv_m), fl(inv_i), fl(eps),
            fl(beta0), fl(mu), fl(mu_w), flag(w.valid), flag(w.near), fl(w.n), fl(w.gap), fl(w.inv_mn), fl(w.inv_mt),
            fl(w.target_n), fl(w.target_t), flag(w.impact), fl(w.tau), fl(w.un0), consts, ints, geo)


def _at_results(floats, walls_pn, partner, geometry):
    """The shapes of ``gauss_seidel_at``'s call results (``N_RETS_AT``); the slots'
    geometry (``_loop._listing_at``) flat, or empty without ``geometry``."""
    vel, omg, pn0 = floats[:3]
    shape = lambda s, d=vel.dtype: jax.ShapeDtypeStruct(s, d)
    cn = partner.size if geometry else 0
    return ((shape(vel.shape), shape(omg.shape), shape(vel.shape), shape(pn0.shape), shape(pn0.shape),
             shape(walls_pn.shape), shape(walls_pn.shape), shape(()), shape((), jnp.int32), shape((), jnp.int32),
             shape(vel.shape), shape(pn0.shape, jnp.uint8), shape(()), shape((2 * cn,)))
            + tuple(shape((cn,)) for _ in range(7)) + (shape((cn,), jnp.uint8), shape((cn,), jnp.uint8)))


def _at_call(static, geometry, floats, walls, w_pn, w_pt, mu, mu_w, partner):
    """The loop's FFI call from positions, with the slots written out if ``geometry``."""
    ops = _at_operands(static, geometry, floats, walls, w_pn, w_pt, mu, mu_w, partner)
    return _call(_at_results(floats, ops[4], partner, geometry), *ops)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _kernel_at(static, floats, walls, w_pn, w_pt, mu, mu_w, partner):
    return _at_call(static, False, floats, walls, w_pn, w_pt, mu, mu_w, partner)[:13]


@functools.partial(_kernel_at.defjvp, symbolic_zeros=True)
def _kernel_at_jvp(static, primals, tangents):
    """The primal from the loop with its slots written out (``_loop._listing_at``), and the
    tangent sweeps (``_tangent_p``) over those very slots, with the slots' tangents in
    closed form (``_solver.pair_slots_jvp``) evaluated at JAX's geometry of the same
    pairs: the sweeps' replays then take the primal's decisions exactly."""
    floats, walls, w_pn, w_pt, mu, mu_w, partner = primals
    dfl, dwalls, dw_pn, dw_pt, dmu, dmu_w = tangents[:6]
    sweeps, tol, friction, relax, dt, v_rest, q = static
    out = _at_call(static, True, floats, walls, w_pn, w_pt, mu, mu_w, partner)
    vel, omg, pn0, pt0, x, x_lo, v, radius, mass, eps, beta0 = floats
    shp = partner.shape
    g = [a.reshape(shp + ((2,) if i == 0 else ())) for i, a in enumerate(out[13:])]
    valid, near, impact = g[8] != 0, g[9] != 0, out[11] != 0
    pairs = Contacts(partner, valid, near, g[0], g[1], g[1], g[1], g[2], g[3], g[4], g[5], impact, g[6], g[7])
    lo = compensated(x)
    zero = lambda t, like: jnp.zeros_like(like) if isinstance(t, SymbolicZero) else t
    sym = lambda like: SymbolicZero(jax.typeof(like).to_tangent_aval())
    dx, dlo, dv, domg, drad, dmass, deps, dbeta0 = (dfl[4], dfl[5], dfl[6], dfl[1], dfl[7], dfl[8], dfl[9], dfl[10])
    _, dpairs = pair_slots_jvp(dt, v_rest, (partner, x, x_lo if lo else None, v, omg, radius, mass, q, eps,
                                             beta0),
                                (None, dx, dlo if lo else None, dv, domg, drad, dmass,
                                 sym(jnp.asarray(q, x.dtype)), deps, dbeta0))
    keep = lambda a: jnp.where(valid, a, 0)
    warm = (keep(pn0), keep(pt0) if friction else jnp.zeros_like(pt0), w_pn, w_pt)
    dwarm = (keep(zero(dfl[2], pn0)), keep(zero(dfl[3], pt0)) if friction else jnp.zeros_like(pt0),
             zero(dw_pn, w_pn), zero(dw_pt, w_pt))
    params = types.SimpleNamespace(mu=mu, mu_wall=mu_w)
    kf, ko, kstatic = kernel_operands(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction,
                                      relax, dt)
    dwalls = jax.tree_util.tree_map(lambda t, like: zero(t, like) if jnp.issubdtype(like.dtype, jnp.inexact) else None,
                                    dwalls, walls, is_leaf=lambda t: isinstance(t, SymbolicZero))
    dinv = jax.jvp(lambda m, r: inverse_masses(m, r, q), (mass, radius), (zero(dmass, mass), zero(drad, radius)))[1]
    dp, dw = dpairs, dwalls
    dk = (zero(dfl[0], vel), zero(domg, omg)) + dwarm + (
        dp.n, dp.gap, zero(drad, radius), dp.inv_mn, dp.inv_mt, dp.target_n, dp.target_t, dp.tau, dp.un0,
        dw.n, dw.gap, dw.inv_mn, dw.inv_mt, dw.target_n, dw.target_t, dw.tau, dw.un0) + dinv + (
        zero(dmu, mu), zero(dmu_w, mu_w))
    dk = tuple(jnp.broadcast_to(jnp.asarray(d, f.dtype), f.shape) for d, f in zip(dk, kf, strict=True))
    d = _tangent_p.bind(*kf, *ko, *dk, static=kstatic, lead=0)
    res, k, swept = out[7:10]
    int_zero = lambda a: np.zeros(np.shape(a), jax.dtypes.float0)
    return out[:13], tuple(d[:7]) + (jnp.zeros_like(res), int_zero(k), int_zero(swept), d[7], int_zero(out[11]),
                                     jnp.zeros_like(out[12]))


def kernel_operands(vel, omg, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction, relax, dt):
    """(floats, others, static): the sweeps' arguments over given slots, as the loop takes them (in
    ``_ffi_operands``' order; a scene without walls gets empty wall slots)."""
    dtype = vel.dtype
    inv_m, inv_i = inverse_masses(mass, radius, q)
    pn, pt, wall_pn, wall_pt = warm
    w, empty = _walls_or_empty(walls, vel)
    w_pn, w_pt = (wall_pn, wall_pt) if walls is not None else (empty, empty)
    c = pairs
    floats = (vel, omg, pn, pt, w_pn, w_pt, c.n, c.gap, radius, c.inv_mn, c.inv_mt, c.target_n, c.target_t, c.tau,
              c.un0, w.n, w.gap, w.inv_mn, w.inv_mt, w.target_n, w.target_t, w.tau, w.un0,
              inv_m, inv_i, params.mu, params.mu_wall)
    floats = tuple(jnp.asarray(a, dtype) for a in floats)
    flag = lambda a: a if a.dtype == jnp.bool_ else a.astype(jnp.bool_)   # PRED: one byte, read as uint8
    others = (c.partner.astype(jnp.int32), flag(c.valid), flag(c.near), flag(c.impact), flag(w.valid), flag(w.near),
              flag(w.impact))
    static = (int(sweeps), float(tol), bool(friction), float(relax), float(dt))
    return floats, others, static


def _ffi_operands(floats, others, static):
    """The call's operands in ``_loop``'s order, with the constants (``N_CONSTS``) and
    (sweeps, friction) broadcast over any leading batch axes of the velocities."""
    (vel, omg, pn, pt, w_pn, w_pt, n, gap, radius, inv_mn, inv_mt, tn, tt, tau, un0, w_n, w_gap, w_inv_mn, w_inv_mt,
     w_tn, w_tt, w_tau, w_un0, inv_m, inv_i, mu, mu_w) = floats
    partner, valid, near, impact, w_valid, w_near, w_impact = others
    sweeps, tol, friction, relax, dt = static
    lead = vel.shape[:-2]
    consts = jnp.broadcast_to(jnp.array([0.0, 0.5 * dt, dt, relax, tol, np.inf, 1 / dt, 0.5, 1.0], vel.dtype),
                              lead + (9,))
    ints = jnp.broadcast_to(jnp.array([sweeps, int(friction)], jnp.int32), lead + (2,))
    return (vel, omg, pn, pt, w_pn, w_pt, partner, valid, near, n, gap, radius, inv_mn, inv_mt, tn, tt, impact, tau,
            un0, w_valid, w_near, w_n, w_gap, w_inv_mn, w_inv_mt, w_tn, w_tt, w_impact, w_tau, w_un0,
            inv_m, inv_i, mu, mu_w, consts, ints)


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


# The tangent map of the sweeps, a primitive linear in its last operands (the floats'
# tangents): evaluated by the tangent sweeps of ``_tangents`` (forward mode), transposed by
# the reverse sweeps of ``_adjoint`` (reverse mode).  ``lead``: leading batch axes.
_tangent_p = jax.extend.core.Primitive("jaxgran_gauss_seidel_tangent")
_tangent_p.multiple_results = True
_N_FLOATS, _N_OTHERS = 27, 7


def _derivative_call(kind, out, ops, extra, static, lead):
    """The FFI call of the tangent ("jvp") or reverse ("vjp") sweeps: the sweeps' operands
    ``ops`` (floats, then others), then ``extra``; the batched handler when ``lead``."""
    floats, others = ops[:_N_FLOATS], ops[_N_FLOATS:_N_FLOATS + _N_OTHERS]
    dtype = floats[0].dtype
    target = _batched_target(kind, dtype) if lead else registered(kind, dtype)
    return jax.ffi.ffi_call(target, out, vmap_method="broadcast_all")(*_ffi_operands(floats, others, static), *extra)


def _tangent(*ops, static, lead):
    dfloats = [jnp.asarray(d, f.dtype) for d, f in zip(ops[_N_FLOATS + _N_OTHERS:], ops[:_N_FLOATS])]
    out = tuple(jax.ShapeDtypeStruct(a.shape, a.dtype) for a in _tangent_abstract(*ops, static=static, lead=lead))
    return list(_derivative_call("jvp", out, ops, dfloats, static, lead))


def _tangent_abstract(*ops, static, lead):
    vel, omg, pn, pt, w_pn, w_pt = ops[:6]
    return [jax.core.ShapedArray(a.shape, a.dtype) for a in (vel, omg, vel, pn, pt, w_pn, w_pt, vel)]


def _tangent_transpose(cts, *ops, static, lead):
    cts = [ad.instantiate_zeros(ct) for ct in cts]
    out = tuple(jax.ShapeDtypeStruct(f.shape, f.dtype) for f in ops[:_N_FLOATS])
    grads = _derivative_call("vjp", out, ops, cts, static, lead)
    return [None] * (_N_FLOATS + _N_OTHERS) + list(grads)


def _tangent_batch(ops, dims, *, static, lead):
    size = next(a.shape[d] for a, d in zip(ops, dims) if d is not batching.not_mapped)
    ops = [jnp.broadcast_to(a, (size,) + a.shape) if d is batching.not_mapped else jnp.moveaxis(a, d, 0)
           for a, d in zip(ops, dims)]
    out = _tangent_p.bind(*ops, static=static, lead=lead + 1)
    return out, [0] * len(out)


_tangent_p.def_impl(_tangent)
_tangent_p.def_abstract_eval(_tangent_abstract)
mlir.register_lowering(_tangent_p, mlir.lower_fun(_tangent, multiple_results=True))
ad.primitive_transposes[_tangent_p] = _tangent_transpose
batching.primitive_batchers[_tangent_p] = _tangent_batch

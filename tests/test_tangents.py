"""Forward mode through the compiled sweep loop (``jaxgran._tangents``): the tangent
sweeps equal forward mode through the vectorised passes (``kernel="xla"``) to round-off,
output by output, on the paper's pile at its release (walls, impacts, lasting contacts),
without friction, in float64, where pairs wait off the loop's lists, at lasting wall
contacts (a column on a floor between rough walls), and under ``vmap``
(``jax.jacfwd``); their transpose is the reverse sweeps (``tests/test_adjoint.py``).

All in the slow job: numba compiles the tangent sweeps' handler in about 65 s cold, a
fifth of the default job's budget, for a path (forward mode) no default test takes."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _step
from jaxgran.scenes import falling_pile, zigzag_column
from test_adjoint import DT, primals, released_pile

pytestmark = pytest.mark.slow


def step_outputs(scene, state, kernel, friction=True):
    """One step's end velocities, spins, displacements and impulses as a function of
    (v, omega, x, eps, mu, mu_wall, beta0) and of the warm-start impulses."""
    solver = jg.Solver(dt=DT, sweeps=3, kernel=kernel, compact=1.0)   # short of convergence

    def f(v, omega, x, eps, mu, mu_wall, beta0, pn, pt, wall_pn, wall_pt):
        params = jg.Params(eps=eps, mu=mu, mu_wall=mu_wall, beta0=beta0)
        cache = dataclasses.replace(state.contacts, pn=pn, pt=pt, wall_pn=wall_pn, wall_pt=wall_pt)
        new, _, _ = _step.advance(scene, params, state.replace(v=v, omega=omega, x=x, contacts=cache), solver,
                                  friction, ())
        c = new.contacts
        return new.v, new.omega, new.x - x, c.pn, c.pt, c.wall_pn, c.wall_pt
    return f


def tangents(args, seed=2):
    """Random tangents of every argument; a warm-start impulse's alike at both slots of a
    pair, as a step moves them."""
    rng = np.random.default_rng(seed)
    return tuple(jnp.asarray(rng.normal(size=np.shape(a)) * (1e-5 if k == 2 else 1.0), a.dtype) if k < 7
                 else jnp.full_like(a, 1e-8 * rng.normal()) for k, a in enumerate(args))


@functools.lru_cache(maxsize=None)
def forward_mode(kernel, friction=True, case="released"):
    """The compiled forward mode of ``step_outputs`` on one of ``CASES``: (args, tangents) -> (out, tangents)."""
    scene, _, state = CASES[case]()
    return jax.jit(lambda a, t: jax.jvp(step_outputs(scene, state, kernel, friction), a, t))


def assert_tangents_agree(t_numba, t_xla, rel):
    """Each output's tangent to ``rel`` of its largest value."""
    names = ("v", "omega", "x", "pn", "pt", "wall_pn", "wall_pt")
    for name, a, b in zip(names, t_numba, t_xla, strict=True):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        np.testing.assert_allclose(a, b, rtol=0, atol=rel * np.max(np.abs(b), initial=0.0) + 1e-30, err_msg=name)


def test_tangent_sweeps_equal_forward_mode_through_the_vectorised_passes():
    args = primals(released_pile()[2])
    t = tangents(args)
    (_, t_numba), (_, t_xla) = forward_mode("numba")(args, t), forward_mode("xla")(args, t)
    # every output moves but the walls' impulses kept for the next step: at the release
    # every wall contact is an impact (the float64 test below has lasting ones)
    assert all(float(jnp.max(jnp.abs(a))) > 0 for a in t_numba[:5])
    assert_tangents_agree(t_numba, t_xla, rel=1e-4)


def test_tangent_sweeps_equal_forward_mode_without_friction():
    args = primals(released_pile()[2])
    t = tangents(args)
    (_, t_numba), (_, t_xla) = forward_mode("numba", False)(args, t), forward_mode("xla", False)(args, t)
    assert_tangents_agree(t_numba, t_xla, rel=1e-4)
    np.testing.assert_array_equal(t_numba[1], t[1])                    # no spin changes: passed through


def test_pairs_that_wait_without_a_warm_start_have_the_vectorised_tangent():
    # moving particles and no warm start: most listed pairs wait off the loop's lists,
    # their tangent only that of the warm start the update takes back
    args = list(primals(released_pile()[2]))
    rng = np.random.default_rng(3)
    args[0] = args[0] + jnp.asarray(rng.normal(scale=2e-4, size=args[0].shape), args[0].dtype)
    args[1] = args[1] + jnp.asarray(rng.normal(scale=0.3, size=args[1].shape), args[1].dtype)
    args[7:] = [jnp.zeros_like(a) for a in args[7:]]
    args, t = tuple(args), tangents(tuple(args), seed=4)
    (_, t_numba), (_, t_xla) = forward_mode("numba")(args, t), forward_mode("xla")(args, t)
    # the loop computes its slots itself (``_loop.solve_at``): an impact of spheres 3e-8 m
    # apart has its time of impact, a cancelling root, to its gap's rounding (0.2 % here),
    # and its shift's tangent moves with it (by 1.6e-4 of the largest)
    assert_tangents_agree(t_numba, t_xla, rel=3e-4)


@functools.lru_cache(maxsize=None)
def small_pile(n):
    scene, params, state = falling_pile("b", n=n, relaxed=False)
    solver = jg.Solver(dt=DT, sweeps=10)
    state = jg.init_contacts(scene, state, solver)
    state, _ = jg.simulate(scene, params, state, solver, 50 * DT, record=(), progress=False)
    return scene, params, state


def test_tangent_sweeps_equal_forward_mode_in_float64(x64):
    state = small_pile(200)[2]
    args = primals(state, jnp.float64)
    assert args[0].dtype == jnp.float64
    t = tangents(args)
    (_, t_numba), (_, t_xla) = forward_mode("numba", case="small")(args, t), forward_mode("xla", case="small")(args, t)
    assert_tangents_agree(t_numba, t_xla, rel=1e-10)


@functools.lru_cache(maxsize=None)
def column():
    """A zigzag column on a floor between rough walls, settled and then pressed down by
    0.5 % of its height: lasting wall contacts that overlap.  (Settled alone, its contacts'
    predicted end gaps sit at the overlap correction's kink, zero, where the loop and the
    vectorised passes round to either side: their one-sided derivatives of the
    positions then differ, in reverse mode as in forward mode.)"""
    scene, params, state = zigzag_column(12, mu_wall=0.5)
    solver = jg.Solver(dt=DT, sweeps=10)
    state = jg.init_contacts(scene, state, solver)
    state, _ = jg.simulate(scene, params, state, solver, 100 * DT, record=(), progress=False)
    x = np.asarray(state.x) * np.array([1.0, 0.995])
    return scene, params, jg.init_contacts(scene, state.replace(x=jnp.asarray(x, state.x.dtype)), solver)


def test_lasting_wall_contacts_have_the_vectorised_tangent():
    args = primals(column()[2])
    t = tangents(args, seed=5)
    (_, t_numba), (_, t_xla) = (forward_mode(k, case="column")(args, t) for k in ("numba", "xla"))
    assert float(jnp.max(jnp.abs(t_numba[5]))) > 0 and float(jnp.max(jnp.abs(t_numba[6]))) > 0
    assert_tangents_agree(t_numba, t_xla, rel=1e-4)


CASES = {"released": released_pile, "small": lambda: small_pile(200), "column": column}


def test_the_forward_derivative_of_a_vmapped_run_is_each_members_own():
    # jax.jacfwd over (mu, mu_wall): the tangent map batched over the two tangents
    scene, _, state = released_pile()
    f = step_outputs(scene, state, "numba")
    args = primals(state)

    def v_end(mu, mu_wall):
        return f(*args[:4], mu, mu_wall, *args[6:])[0]
    jac = jax.jit(jax.jacfwd(v_end, argnums=(0, 1)))(args[4], args[5])
    for k in range(2):
        one = jax.jit(lambda a: jax.jvp(v_end, a, tuple(jnp.ones_like(x) if j == k else jnp.zeros_like(x)
                                                          for j, x in enumerate(a)))[1])((args[4], args[5]))
        np.testing.assert_allclose(np.asarray(jac[k]), np.asarray(one), rtol=0,
                                   atol=1e-6 * float(jnp.max(jnp.abs(one))) + 1e-30)
    assert float(jnp.max(jnp.abs(jac[0]))) > 0

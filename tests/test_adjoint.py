"""Reverse mode through the compiled sweep loop (``jaxgran._adjoint``): the reverse sweeps
are the transpose of the sweeps' tangent map, so a gradient through ``kernel="numba"``
equals the one through the vectorised passes (``kernel="xla"``) to round-off, on the
paper's pile with walls and friction, under ``vmap``, and matches the closed form of a
collision; the slow job adds float64, no friction, and the transpose of forward mode (the tangent
sweeps, tests/test_tangents.py)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _native, _step
from jaxgran.scenes import box_gas, falling_pile

DT = 2e-5


@functools.lru_cache(maxsize=None)
def released_pile():
    """The paper's pile (preset b) at its release: impacts, lasting contacts, walls."""
    scene, params, state = falling_pile("b")
    return scene, params, jg.init_contacts(scene, state, jg.Solver(dt=DT))


def one_step(scene, state, kernel, friction=True):
    """A scalar of one step's end state and impulses, as a function of (v, omega, x, eps,
    mu, mu_wall, beta0) and of the warm-start impulses (pn, pt, wall_pn, wall_pt)."""
    # 3 sweeps: short of convergence, so that the warm start matters
    solver = jg.Solver(dt=DT, sweeps=3, kernel=kernel, compact=1.0)
    rng = np.random.default_rng(1)
    w_state = rng.normal(size=(3,) + state.v.shape)
    w_imp = [rng.normal(size=np.shape(a)) for a in (state.contacts.pn, state.contacts.wall_pn)]

    def f(v, omega, x, eps, mu, mu_wall, beta0, pn, pt, wall_pn, wall_pt):
        params = jg.Params(eps=eps, mu=mu, mu_wall=mu_wall, beta0=beta0)
        c = state.contacts
        cache = dataclasses.replace(c, pn=pn, pt=pt, wall_pn=wall_pn, wall_pt=wall_pt)
        start = state.replace(v=v, omega=omega, x=x, contacts=cache)
        new, _, _ = _step.advance(scene, params, start, solver, friction, ())
        w = [jnp.asarray(a, v.dtype) for a in w_state]
        wp, ww = (jnp.asarray(a, v.dtype) for a in w_imp)
        return (jnp.sum(w[0] * new.v) + 1e-3 * jnp.sum(w[1][:, 0] * new.omega) + 1e4 * jnp.sum(w[2] * (new.x - x))
                + 1e4 * (jnp.sum(wp * (new.contacts.pn + new.contacts.pt))
                         + jnp.sum(ww * (new.contacts.wall_pn + new.contacts.wall_pt))))
    return f


ARGS = tuple(range(11))


@functools.lru_cache(maxsize=None)
def gradient(kernel, friction=True):
    """The compiled gradient of ``one_step`` on the released pile, in every argument."""
    scene, _, state = released_pile()
    return jax.jit(jax.grad(one_step(scene, state, kernel, friction), argnums=ARGS))


def primals(state, dtype=jnp.float32):
    c = lambda a: jnp.asarray(a, dtype)
    pn, wall_pn = state.contacts.pn, state.contacts.wall_pn
    return (state.v, state.omega, state.x, c(0.9), c(0.5), c(0.4), c(0.2), jnp.full_like(pn, 1e-7),
            jnp.full_like(pn, 2e-8), jnp.full_like(wall_pn, 1e-7), jnp.full_like(wall_pn, -2e-8))


def pair_total(g, partner):
    """A pair slot's derivative plus its partner slot's: the reverse sweeps take a pair's
    two slots as one, exactly so for the symmetric data a step computes."""
    g, partner = np.asarray(g, np.float64), np.asarray(partner)
    n = g.shape[1]
    other = g[np.arange(g.shape[0])[:, None], np.minimum(partner, n - 1)]
    return np.where(partner < n, g + other, g)


def assert_gradients_agree(g_numba, g_xla, scene, state, rel):
    """Each argument's gradient to ``rel`` of its largest value; an impulse's (arguments 7
    to 10) to ``rel`` of the velocities' over the lightest mass, the size of the terms
    that cancel in it."""
    impulse_scale = float(np.max(np.abs(np.asarray(g_xla[0])))) / float(np.min(np.asarray(scene.mass)))
    for k, (a, b) in enumerate(zip(g_numba, g_xla, strict=True)):
        if k in (7, 8):
            a, b = pair_total(a, state.contacts.partner), pair_total(b, state.contacts.partner)
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        scale = impulse_scale if k >= 7 else np.max(np.abs(b), initial=0.0)
        np.testing.assert_allclose(a, b, rtol=0, atol=rel * scale + 1e-30, err_msg=f"argument {k}")


def sized_step(kernel):
    """A scalar of one step of the released pile as a function of the radii and masses."""
    scene, params, state = released_pile()
    solver = jg.Solver(dt=DT, sweeps=3, kernel=kernel, compact=1.0)
    w = jnp.asarray(np.random.default_rng(3).normal(size=(2,) + state.v.shape), state.v.dtype)

    def f(radius, mass):
        new, _, _ = _step.advance(scene.replace(radius=radius, mass=mass), params, state, solver, True, ())
        return jnp.sum(w[0] * new.v) + 1e4 * jnp.sum(w[1] * (new.x - state.x)) + 1e-3 * jnp.sum(w[1][:, 0] * new.omega)
    return f


@pytest.mark.slow       # forward mode: the tangent sweeps' handler compiles in about 65 s cold
def test_the_loops_take_derivatives_in_radii_and_masses_as_the_vectorised_passes():
    # the radii move every gap, time of impact and slip, the masses every W_n and W_t: the
    # loops take those in closed form (``_tangents.slots_dot``, ``_adjoint.slots_back``), the
    # vectorised passes by JAX's derivative of the slots
    scene = released_pile()[0]
    primal = (scene.radius, scene.mass)
    rng = np.random.default_rng(4)
    tangent = tuple(jnp.asarray(rng.normal(size=a.shape) * a, a.dtype) for a in primal)
    by = {k: (jax.jit(jax.grad(sized_step(k), argnums=(0, 1)))(*primal),
              jax.jit(lambda p, t, k=k: jax.jvp(sized_step(k), p, t)[1])(primal, tangent)) for k in ("numba", "xla")}
    for a, b in zip(by["numba"][0], by["xla"][0], strict=True):
        assert float(jnp.max(jnp.abs(b))) > 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-4 * float(jnp.max(jnp.abs(b))))
    np.testing.assert_allclose(float(by["numba"][1]), float(by["xla"][1]), rtol=1e-4)


def test_reverse_sweeps_equal_reverse_mode_through_the_vectorised_passes():
    args = primals(released_pile()[2])
    g_numba, g_xla = gradient("numba")(*args), gradient("xla")(*args)
    # every argument matters but mu_wall: no wall contact slides at the release
    assert all(float(jnp.max(jnp.abs(g))) > 0 for k, g in enumerate(g_numba) if k != 5)
    scene, _, state = released_pile()
    assert_gradients_agree(g_numba, g_xla, scene, state, rel=1e-4)


def test_pairs_that_wait_without_a_warm_start_have_the_vectorised_gradient():
    # moving particles and no warm start: most listed pairs wait off the loop's lists
    # (``_loop.solve_at``), their derivative only that of the warm start the update takes back
    scene, _, state = released_pile()
    args = list(primals(state))
    rng = np.random.default_rng(3)
    args[0] = args[0] + jnp.asarray(rng.normal(scale=2e-4, size=args[0].shape), args[0].dtype)
    args[1] = args[1] + jnp.asarray(rng.normal(scale=0.3, size=args[1].shape), args[1].dtype)
    args[7:] = [jnp.zeros_like(a) for a in args[7:]]
    g_numba, g_xla = gradient("numba")(*args), gradient("xla")(*args)
    assert float(jnp.max(jnp.abs(g_numba[7]))) > 0
    assert_gradients_agree(g_numba, g_xla, scene, state, rel=1e-4)


@pytest.mark.slow
def test_slots_that_sleep_keep_the_vectorised_gradient():
    # 4 ms into the fall most walls and correction candidates sleep after their first
    # visit (``_loop._sweeps``): their skipped visits have an identity derivative
    scene, params, state = released_pile()
    state = jg.init_contacts(scene, jg.simulate(scene, params, state, jg.Solver(dt=DT), t_end=0.004,
                                                progress=False)[0], jg.Solver(dt=DT))
    args = primals(state)
    g_numba, g_xla = (jax.jit(jax.grad(one_step(scene, state, kernel), argnums=ARGS))(*args)
                      for kernel in ("numba", "xla"))
    assert float(jnp.max(jnp.abs(g_numba[0]))) > 0
    assert_gradients_agree(g_numba, g_xla, scene, state, rel=1e-4)


@pytest.mark.slow
def test_reverse_sweeps_equal_reverse_mode_without_friction():
    # (the default job reverses a frictionless run in the collision's closed form below)
    args = primals(released_pile()[2])
    g_numba, g_xla = gradient("numba", False)(*args), gradient("xla", False)(*args)
    scene, _, state = released_pile()
    assert_gradients_agree(g_numba, g_xla, scene, state, rel=1e-4)
    # no spin changes: the end spins' derivative in the start spins is the weight itself
    assert float(jnp.max(jnp.abs(g_numba[1]))) > 0


@pytest.mark.slow
def test_reverse_sweeps_equal_reverse_mode_in_float64(x64):
    scene, params, state = falling_pile("b", n=200, relaxed=False)
    solver = jg.Solver(dt=DT, sweeps=10)
    state = jg.init_contacts(scene, state, solver)
    state, _ = jg.simulate(scene, params, state, solver, 50 * DT, record=(), progress=False)
    args = primals(state, jnp.float64)
    assert args[0].dtype == jnp.float64
    grads = {k: jax.jit(jax.grad(one_step(scene, state, k), argnums=ARGS))(*args)
             for k in ("xla", "numba")}
    assert_gradients_agree(grads["numba"], grads["xla"], scene, state, rel=1e-10)


@pytest.mark.slow
def test_reverse_sweeps_are_the_transpose_of_the_forward_tangents():
    # <c, J t> by forward mode (the tangent sweeps, ``_tangents``) = <J^T c, t> by the reverse sweeps
    scene, _, state = released_pile()
    f = one_step(scene, state, "numba")
    args = primals(state)
    rng = np.random.default_rng(2)
    # the warm-start impulses moved alike at both slots of a pair, as a step moves them
    t = tuple(jnp.asarray(rng.normal(size=np.shape(a)) * (1e-5 if k == 2 else 1.0), a.dtype) if k < 7
              else jnp.full_like(a, 1e-8 * rng.normal()) for k, a in enumerate(args))
    _, jt = jax.jit(lambda *a: jax.jvp(f, a, t))(*args)
    g = gradient("numba")(*args)
    terms = [np.asarray(a, np.float64) * np.asarray(b, np.float64) for a, b in zip(g, t)]
    reverse, scale = sum(float(np.sum(x)) for x in terms), sum(float(np.sum(np.abs(x))) for x in terms)
    assert abs(reverse - float(jt)) <= 1e-5 * scale


def test_the_gradient_of_a_vmapped_run_is_each_members_own():
    # the reverse sweeps of a batch at once (the tangent map batched, then transposed)
    scene, _, state = released_pile()
    f = one_step(scene, state, "numba")
    args = primals(state)
    mus = jnp.array([0.1, 0.5, 1.0], jnp.float32)
    batch = jax.jit(jax.grad(lambda m: jnp.sum(jax.vmap(lambda mu: f(*args[:4], mu, *args[5:]))(m))))(mus)
    assert ("jaxgran_vjp_threads_float32" in _native._HANDLERS) == _native.member_threads()
    for k, mu in enumerate(mus):
        np.testing.assert_allclose(float(batch[k]), float(gradient("numba")(*args[:4], mu, *args[5:])[4]),
                                   rtol=1e-5)


def test_the_gradient_of_a_collision_is_its_closed_form():
    # equal spheres head on at +-u, no friction: v1' = -eps u, so dv1'/deps = -u
    scene, params, _ = box_gas(2)
    scene = scene.replace(walls=jg.Walls())
    u = 0.2
    x = jnp.array([[0.0, 0.0], [1.5e-3, 0.0]], jnp.float32)
    v = jnp.array([[u, 0.0], [-u, 0.0]], jnp.float32)
    state = jg.init_contacts(scene, jg.State(x=x, v=v, omega=jnp.zeros(2, jnp.float32)), jg.Solver(dt=1e-5))
    solver = jg.Solver(dt=1e-5, sweeps=5, kernel="numba")

    def v1(eps):
        final, _, _ = jg.rollout(scene, params.replace(eps=eps), state, solver, 300)
        return final.v[0, 0]

    eps = jnp.float32(0.5)
    np.testing.assert_allclose(float(v1(eps)), -0.5 * u, atol=1e-6)
    np.testing.assert_allclose(float(jax.jit(jax.grad(v1))(eps)), -u, rtol=1e-4)


def _pile_slots_args(scene, state):
    """A state of the released pile with random velocities and spins (impacts, lasting
    contacts and separations), as ``_solver._pair_slots`` takes it."""
    rng = np.random.default_rng(4)
    v = state.v + jnp.asarray(rng.normal(scale=0.3, size=state.v.shape), state.v.dtype)
    omega = state.omega + jnp.asarray(rng.normal(scale=30.0, size=state.omega.shape), state.v.dtype)
    c = state.contacts
    return (c.partner, state.x, c.x_lo, v, omega, scene.radius, scene.mass, scene.q,
            jnp.float32(0.9), jnp.float32(0.3))


def test_the_slots_closed_form_tangents_are_jaxs_derivative_of_their_expressions():
    from jaxgran import _solver
    scene, _, state = released_pile()
    args = _pile_slots_args(scene, state)
    static = (DT, 2 * 9.81 * DT)
    rng = np.random.default_rng(5)
    # tangents of x, x_lo, v, omega, eps and beta0 (radius, mass and q fixed)
    tangents = tuple(jnp.asarray(rng.normal(size=np.shape(a)), jnp.float32) if k in (1, 2, 3, 4, 8, 9)
                     else None for k, a in enumerate(args))

    def along(f):
        diff = [k for k, t in enumerate(tangents) if t is not None]
        g = lambda *d: f(*[d[diff.index(k)] if k in diff else a for k, a in enumerate(args)], *static)
        return jax.jit(lambda: jax.jvp(g, tuple(args[k] for k in diff), tuple(tangents[k] for k in diff)))()

    mine, theirs = along(_solver._pair_slots), along(lambda *a: _solver._pair_geometry(*a)[0])
    assert int(jnp.sum(mine[0].impact)) > 100          # the time of impact's tangent is exercised
    for name in ("n", "gap", "target_n", "target_t", "tau", "un0"):
        a, b = np.asarray(getattr(mine[1], name), np.float64), np.asarray(getattr(theirs[1], name), np.float64)
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-5 * np.max(np.abs(b)), err_msg=name)


def test_a_tangent_of_the_radii_takes_the_gap_down_by_both_radii():
    # gap = |d| - r_a - r_b: growing every radius by dr closes every pair's gap by 2 dr
    from jaxgran import _solver
    scene, _, state = released_pile()
    args = _pile_slots_args(scene, state)
    f = lambda r: _solver._pair_slots(*args[:5], r, *args[6:], DT, 2 * 9.81 * DT).gap
    _, dgap = jax.jit(lambda r: jax.jvp(f, (r,), (jnp.ones_like(r),)))(args[5])
    listed = np.asarray(state.contacts.partner) < scene.n
    np.testing.assert_allclose(np.asarray(dgap)[listed], -2.0, rtol=1e-6)

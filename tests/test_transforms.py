"""jit, vmap and grad compose on the public functions; effects are compiled out."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _contacts
from jaxgran._rollout import rollout_jit as _rollout_jit

from closed_forms import ball_gap

R, M, G = 5e-4, 1e-3, 9.81


def channel(n=6, walls=jg.Walls(left=0.0, right=4e-3, bottom=0.0), gravity=(0.0, -G), seed=0):
    rng = np.random.default_rng(seed)
    x = np.array([[0.8e-3 + 1.2e-3 * (k % 3), 1.5e-3 + 1.3e-3 * (k // 3)] for k in range(n)])
    v = rng.normal(0, 0.3, (n, 2))
    w = rng.normal(0, 300, n)
    scene = jg.Scene(radius=jnp.full(n, R), mass=jnp.full(n, M), walls=walls, gravity=gravity)
    return scene, jg.State(jnp.array(x), jnp.array(v), jnp.array(w))


def mean_height(scene, state, solver, n_steps, eps, mu, beta0, v0):
    params = jg.Params(eps=eps, mu=mu, beta0=beta0)
    fin, _, _ = jg.rollout(scene, params, state.replace(v=v0), solver, n_steps)
    return jnp.mean(fin.x[:, 1])


def test_changing_a_parameter_value_does_not_recompile():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3)
    state = jg.init_contacts(scene, state, solver)
    f = jax.jit(lambda p, s: jg.rollout(scene, p, s, solver, 5)[0].x)
    f(jg.Params(eps=0.9, mu=0.3, beta0=0.2), state)
    f(jg.Params(eps=0.5, mu=0.7, beta0=-0.4), state)
    f(jg.Params(eps=0.1, mu=0.1, beta0=0.9), state.replace(v=state.v * 2))
    assert f._cache_size() == 1


@pytest.mark.slow   # twin: test_changing_a_parameter_value_does_not_recompile (the same cache, by rollout)
def test_simulate_compiles_once_for_floats_and_arrays_of_parameters():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=2)
    jg.simulate(scene, jg.Params(eps=0.9, mu=0.3, beta0=0.2), state, solver, 1e-3)
    before = _rollout_jit._cache_size()
    jg.simulate(scene, jg.Params(eps=0.5, mu=0.7, beta0=-0.4), state, solver, 1e-3)
    jg.simulate(scene, jg.Params(eps=jnp.asarray(0.1), mu=np.float64(0.2), beta0=jnp.asarray(0.9)),
                state, solver, 1e-3)
    assert _rollout_jit._cache_size() == before


def test_changing_an_effect_flag_recompiles():
    scene, state = channel()
    state = jg.init_contacts(scene, state, jg.Solver(dt=1e-4))
    params = jg.Params(eps=0.9, mu=0.3, beta0=0.2)
    before = _rollout_jit._cache_size()
    _rollout_jit(scene, params, state, jg.Solver(dt=1e-4, sweeps=3, friction=True), 5)
    _rollout_jit(scene, params, state, jg.Solver(dt=1e-4, sweeps=3, friction=True), 5)
    mid = _rollout_jit._cache_size()
    _rollout_jit(scene, params, state, jg.Solver(dt=1e-4, sweeps=3, friction=False), 5)
    assert mid == before + 1
    assert _rollout_jit._cache_size() == mid + 1


def build_size(scene, state):
    """Lines of the lowered neighbour-list build (integers only, untouched by any effect)."""
    c = state.contacts
    build = jax.jit(lambda x: _contacts._structure(x, scene.radius, c.skin, c.max_neighbors, c.max_per_cell,
                                                   c.max_colors, c.color_rounds))
    return len(build.lower(state.x).as_text().splitlines())


def lowered_size(scene, params, state, solver, record=()):
    """Lines of the lowered program less its neighbour-list build's (which would only
    dilute the comparisons); ``params`` stay concrete, so effects are inferred."""
    text = jax.jit(lambda s: jg.rollout(scene, params, s, solver, 4, record=record)).lower(state).as_text()
    return len(text.splitlines()) - build_size(scene, state)


def test_a_frictionless_scene_compiles_no_friction_or_rotation():
    # the program's size is measured with the vectorised sweeps, which are part of it; the
    # compiled loop (kernel "numba") skips friction by a flag (tests/test_kernel.py)
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3, kernel="xla")
    state = jg.init_contacts(scene, state, solver)
    rough = lowered_size(scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state, solver)
    smooth = lowered_size(scene, jg.Params(eps=0.9, mu=0.0, beta0=0.2), state, solver)
    assert not jg.friction_on(solver, jg.Params(eps=0.9, mu=0.0))
    assert jg.friction_on(solver, jg.Params(eps=0.9, mu=0.5, beta0=0.2))
    assert smooth < 0.9 * rough
    # under a trace the user declares it: Solver(friction=False) gives the same program
    declared = jax.jit(lambda p, s: jg.rollout(scene, p, s, solver.replace(friction=False), 4)[0])
    text = declared.lower(jg.Params(eps=0.9, mu=0.0), state).as_text()
    assert len(text.splitlines()) - build_size(scene, state) < 0.9 * rough
    # and the frictionless program leaves spins untouched
    fin, _, _ = jg.rollout(scene, jg.Params(eps=0.9, mu=0.0), state, solver, 50)
    np.testing.assert_array_equal(np.asarray(fin.omega), np.asarray(state.omega))


def test_a_scene_without_walls_compiles_no_wall_contacts():
    scene, state = channel()
    free = scene.replace(walls=jg.Walls())
    solver = jg.Solver(dt=1e-4, sweeps=3)
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    walled = lowered_size(scene, params, jg.init_contacts(scene, state, solver), solver)
    bare = lowered_size(free, params, jg.init_contacts(free, state, solver), solver)
    assert bare < 0.9 * walled


def test_zero_gravity_and_unrequested_observables_cost_nothing():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3)
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    state = jg.init_contacts(scene, state, solver)
    base = lowered_size(scene, params, state, solver)
    weightless = lowered_size(scene.replace(gravity=(0.0, 0.0)), params, state, solver)
    everything = lowered_size(scene, params, state, solver, record=("impacts", "impulse", "wall_impulse", "contacts"))
    assert weightless < base
    assert everything > base


@pytest.mark.slow   # twin: test_sweep's test_vmapped_and_mapped_members_agree (a vmapped grid equals its members)
def test_vmap_over_eight_parameter_pairs_matches_single_runs():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3)
    state = jg.init_contacts(scene, state, solver)
    mus = jnp.linspace(0.0, 1.0, 8)
    epss = jnp.linspace(0.5, 1.0, 8)
    batch = jg.Params(eps=epss, mu=mus, beta0=0.2)
    run = lambda p: jg.rollout(scene, p, state, solver, 60)[0].x
    xs = jax.jit(jax.vmap(run, in_axes=(jg.Params(0, 0, None, 0, 0, None),)))(batch)
    assert xs.shape == (8,) + state.x.shape
    single = jax.jit(run)
    for k in (0, 3, 7):
        one = single(jg.Params(eps=epss[k], mu=mus[k], beta0=0.2))
        np.testing.assert_allclose(np.asarray(xs[k]), np.asarray(one), rtol=0, atol=1e-7)


@pytest.mark.slow   # twin: test_vmap_over_eight_parameter_pairs_matches_single_runs
def test_vmap_over_states_with_a_shared_capacity():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3)
    states = [channel(seed=s)[1] for s in range(3)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    batch = jg.init_contacts(scene, batch, solver)
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    run = jax.jit(lambda s: jg.rollout(scene, params, s, solver, 50)[0].x)
    xs = jax.vmap(run)(batch)
    for k in range(len(states)):
        member = jax.tree_util.tree_map(lambda a: a[k], batch)
        np.testing.assert_allclose(np.asarray(xs[k]), np.asarray(run(member)), rtol=0, atol=1e-6)


@pytest.mark.slow   # twin: test_bouncing_ball_gradient_is_the_physical_sensitivity[eps] (closed form)
def test_gradients_of_a_rollout_match_central_differences(x64):
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=10)
    state = jg.init_contacts(scene, state, solver)
    f = jax.jit(lambda e, m, b, v: mean_height(scene, state, solver, 200, e, m, b, v))
    args = (0.8, 0.4, 0.2, state.v)
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(*args)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    for k, h in ((0, 1e-6), (1, 1e-6), (2, 1e-6)):
        up = list(args); dn = list(args)
        up[k] += h; dn[k] -= h
        fd = (f(*up) - f(*dn)) / (2 * h)
        assert abs(float(grads[k]) - float(fd)) <= 0.03 * abs(float(fd)) + 1e-9, (k, grads[k], fd)
    assert abs(float(grads[1])) > 1e-6          # friction really matters here
    dv = jnp.zeros_like(state.v).at[2, 0].set(1.0)
    fd = (f(*args[:3], state.v + 1e-6 * dv) - f(*args[:3], state.v - 1e-6 * dv)) / 2e-6
    np.testing.assert_allclose(float(grads[3][2, 0]), float(fd), rtol=0.03, atol=1e-9)


# both in the slow job; twin: test_sensitivity's bouncing-ball gradient in eps against the closed form
@pytest.mark.slow
@pytest.mark.parametrize("wrt", ["h0", "eps"])
def test_bouncing_ball_gradient_is_the_physical_sensitivity(x64, wrt):
    h0, eps, dt, T = 0.01, 0.8, 1e-5, 0.12     # T: in the third flight, away from impacts
    scene = jg.Scene(radius=jnp.array([R]), mass=jnp.array([M]), walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    solver = jg.Solver(dt=dt, sweeps=2)
    state = jg.init_contacts(scene, jg.State(jnp.array([[0.0, R + h0]]), jnp.zeros((1, 2)), jnp.zeros(1)), solver)

    def height(h, e):
        st = state.replace(x=state.x.at[0, 1].add(h - h0))
        return jg.rollout(scene, jg.Params(eps=e), st, solver, int(round(T / dt)))[0].x[0, 1] - R

    argnum = 0 if wrt == "h0" else 1
    grad = float(jax.jit(jax.grad(height, argnums=argnum))(h0, eps))
    k = 1e-7
    if wrt == "h0":
        exact = (ball_gap(T, h0 + k, eps) - ball_gap(T, h0 - k, eps)) / (2 * k)
    else:
        exact = (ball_gap(T, h0, eps + k) - ball_gap(T, h0, eps - k)) / (2 * k)
    assert abs(exact - 1.0) > 0.5                # the frozen-event answer would be far off
    np.testing.assert_allclose(grad, exact, rtol=0.03)


@pytest.mark.slow   # twin: test_coincident_centres_get_a_defined_normal_and_separate (forward), the bouncing-ball gradient
def test_gradient_at_coincident_centres_is_finite():
    scene = jg.Scene(radius=jnp.array([R, R]), mass=jnp.array([M, M]), gravity=(0.0, 0.0))
    state = jg.State(jnp.zeros((2, 2)), jnp.array([[0.1, 0.0], [-0.1, 0.0]]), jnp.zeros(2))
    solver = jg.Solver(dt=1e-5, sweeps=3)
    state = jg.init_contacts(scene, state, solver)

    def f(v):
        fin, _, _ = jg.rollout(scene, jg.Params(eps=0.5, mu=0.5, beta0=0.2), state.replace(v=v), solver, 3)
        return jnp.sum(fin.x ** 2) + jnp.sum(fin.v ** 2)

    val, g = jax.value_and_grad(f)(state.v)
    assert np.isfinite(float(val)) and np.all(np.isfinite(np.asarray(g)))


def test_jit_of_step_runs_and_reports_info():
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=3)
    state = jg.init_contacts(scene, state, solver)
    stepper = jax.jit(jg.step, static_argnums=3)
    new, info = stepper(scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state, solver)
    assert set(info) >= {"n_contacts", "max_overlap", "residual", "overflow"}
    assert float(new.t) == pytest.approx(1e-4)


@pytest.mark.slow   # twin: test_a_frictionless_scene_compiles_no_friction_or_rotation (the same flag, by rollout)
def test_simulate_compiles_friction_out_for_a_frictionless_scene(monkeypatch):
    import jaxgran._simulate as simulate_module
    seen = []
    real = simulate_module.rollout_jit

    def spy(scene, params, state, solver, *args, **kw):
        seen.append(solver.friction)
        return real(scene, params, state, solver, *args, **kw)

    monkeypatch.setattr(simulate_module, "rollout_jit", spy)
    scene, state = channel()
    solver = jg.Solver(dt=1e-4, sweeps=2)
    jg.simulate(scene, jg.Params(eps=0.9, mu=0.3, beta0=0.2), state, solver, 1e-3)
    fin, _ = jg.simulate(scene, jg.Params(eps=0.9, mu=0.0, beta0=0.2), state, solver, 1e-3)
    assert seen[0] is True and seen[-1] is False
    np.testing.assert_array_equal(np.asarray(fin.omega), np.asarray(state.omega))

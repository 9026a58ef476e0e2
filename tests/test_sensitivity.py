"""jaxgran.sensitivity against closed forms, finite differences and its own batched form;
jaxgran.fit's bounds on every iterate.

The default job compiles one program: one sphere over a floor, a loss of its centre's
x + z at T, differentiated in the floor's (mu_wall, eps_wall), for a dropped sphere
(bouncing ball: d h/d eps) and for a sphere launched sliding along the floor (d x/d mu);
the bounds test fits with the same program.  The rest (d h/d h0, the incline, a pile
against finite differences, ensembles, forward mode, coincident spheres) is slow."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import losses
from jaxgran.scenes import bouncing_ball

from closed_forms import ball_gap

G, R, Q = 9.81, 5e-4, 0.4
T = 0.035                        # the dropped sphere is in its second flight, far from both impacts
H0, EPS, MU = 0.002, 0.8, 0.3
V_SLIDE = 0.1                    # m/s: slides until t_r = V / (mu g (1 + 1/q)) = 9.7 ms, then rolls
SOLVER = jg.Solver(dt=1e-5, sweeps=2)


WRT = ("mu_wall", "eps_wall")


@pytest.fixture(scope="module")
def one_sphere():
    scene, params, dropped = bouncing_ball(H0, EPS, mu=MU, beta0=0.2)
    sliding = dropped.replace(x=jnp.asarray(np.array([[0.0, R]])), v=jnp.asarray(np.array([[V_SLIDE, 0.0]])))
    loss = losses.com_position(scene, T, component="x") + losses.com_height(scene, T)
    run = lambda st: jg.sensitivity(loss, scene, params, st, SOLVER, T, wrt=WRT)
    return {"dropped": run(dropped), "sliding": run(sliding), "problem": (loss, scene, params, dropped)}


def closed_form_height_derivatives():
    k = 1e-7
    dh_dh0 = (ball_gap(T, H0 + k, EPS) - ball_gap(T, H0 - k, EPS)) / (2 * k)
    dh_deps = (ball_gap(T, H0, EPS + k) - ball_gap(T, H0, EPS - k)) / (2 * k)
    return dh_dh0, dh_deps


def test_bouncing_ball_height_gradient_in_eps_is_the_closed_form(one_sphere):
    value, g = one_sphere["dropped"]
    assert value == pytest.approx(R + ball_gap(T, H0, EPS), rel=2e-3)
    _, dh_deps = closed_form_height_derivatives()
    np.testing.assert_allclose(g["eps_wall"], dh_deps, rtol=0.03)
    assert abs(g["mu_wall"]) < 1e-6 * abs(dh_deps)   # a spinless drop meets no friction


@pytest.mark.slow
def test_bouncing_ball_height_gradient_in_h0_is_the_closed_form():
    scene, params, state = bouncing_ball(H0, EPS)
    value, g = jg.sensitivity(losses.com_height(scene, T), scene, params, state, SOLVER, T, wrt=("x0",))
    dh_dh0, _ = closed_form_height_derivatives()
    assert abs(dh_dh0 - 1) > 0.3                  # the frozen-event derivative would be 1
    np.testing.assert_allclose(g["x0"][0, 1], dh_dh0, rtol=0.03)
    assert g["x0"][0, 0] == 0


def test_sliding_sphere_position_gradient_in_mu_is_the_closed_form(one_sphere):
    value, g = one_sphere["sliding"]
    t_r = V_SLIDE / (MU * G * (1 + 1 / Q))
    v_roll = V_SLIDE / (1 + Q)
    x_end = V_SLIDE * t_r - 0.5 * MU * G * t_r ** 2 + v_roll * (T - t_r)
    assert value == pytest.approx(x_end + R, rel=2e-3)
    # d x/d mu = -g t_r^2 / 2: sliding at mu g until t_r; the later rolling does not depend on mu
    np.testing.assert_allclose(g["mu_wall"], -0.5 * G * t_r ** 2, rtol=0.03)
    assert abs(g["eps_wall"]) < 0.01 * 0.5 * G * t_r ** 2     # a resting contact does not bounce


def fit_iterates(one_sphere, sign, **kw):
    """Sign-gradient steps of 3 in the unconstrained coordinate: up (sign +1) or down the loss."""
    import optax

    loss, scene, params, state = one_sphere["problem"]
    opt = optax.chain(optax.scale_by_sign(), optax.scale(3.0 * sign))
    return jg.fit(loss, scene, params, state, SOLVER, T, wrt=WRT, optimizer=opt, steps=6, **kw)


def test_fit_keeps_every_iterate_inside_the_parameter_bounds(one_sphere):
    # ascent drives eps_wall (d h/d eps > 0) into its upper bound; descent jumps down until
    # the ball no longer bounces before T (where the gradient vanishes)
    up, hist = fit_iterates(one_sphere, +1)
    assert len(hist["loss"]) == 6 and len(hist["eps_wall"]) == 7
    assert np.all((hist["eps_wall"] >= 0) & (hist["eps_wall"] <= 1)) and hist["eps_wall"][-1] > 0.9999
    assert np.all(hist["mu_wall"] >= 0)
    assert 0 <= up.eps_wall <= 1 and up.eps_wall == hist["eps_wall"][-1]
    assert hist["loss"][-1] > hist["loss"][0]
    _, hist = fit_iterates(one_sphere, -1)
    assert np.all((hist["eps_wall"] >= 0) & (hist["eps_wall"] <= 1)) and hist["eps_wall"][-1] < 0.5
    assert hist["loss"][-1] < hist["loss"][0]
    _, hist = fit_iterates(one_sphere, +1, bounds={"eps_wall": (0.5, 0.95)})
    assert np.all((hist["eps_wall"] >= 0.5) & (hist["eps_wall"] <= 0.95)) and hist["eps_wall"][-1] > 0.9499
    with pytest.raises(ValueError, match="inside eps_wall's range"):
        fit_iterates(one_sphere, +1, bounds={"eps_wall": (0.5, 1.2)})
    with pytest.raises(ValueError, match=r"\['beta0'\]"):
        fit_iterates(one_sphere, +1, bounds={"beta0": (0.0, 0.5)})


def test_bad_inputs_raise_naming_the_value():
    scene, params, state = bouncing_ball(H0, EPS)
    loss = losses.com_height(scene, 1e-3)
    run = lambda **kw: jg.sensitivity(loss, scene, params, state, kw.pop("solver", SOLVER), 1e-3, **kw)
    with pytest.raises(ValueError, match=r"\['mu_floor', 'h0'\]"):
        run(wrt=("mu_floor", "eps", "h0"))
    with pytest.raises(ValueError, match="tol=0"):
        run(solver=jg.Solver(dt=1e-5, tol=1e-6, kernel="xla"))
    with pytest.raises(ValueError, match="mode"):
        run(mode="backward")
    with pytest.raises(ValueError, match="ensemble = 3 but state holds 1"):
        run(ensemble=3)
    with pytest.raises(TypeError, match="checkpoint"):
        run(checkpoint="yes")
    with pytest.raises(ValueError, match="repeat"):
        run(wrt=("eps", "eps"))
    with pytest.raises(ValueError, match="whole multiple"):
        run(every=3e-6)
    with pytest.raises(TypeError, match="loss"):
        jg.sensitivity(None, scene, params, state, SOLVER, 1e-3)


# ---------------------------------------------------------------------------- slow

@pytest.mark.slow
@pytest.mark.parametrize("mu", [0.2, 1.0])
def test_sphere_on_an_incline_slides_or_rolls_as_the_closed_form(mu):
    # gravity tilted by theta: with mu < tan(theta) q / (1 + q)... it slides at g (sin - mu cos), else rolls at g sin / (1 + q)
    theta = math.radians(60)
    scene, params, state = bouncing_ball(0.0, 0.5, mu=mu, beta0=0.2)
    scene = scene.replace(gravity=(G * math.sin(theta), -G * math.cos(theta)))
    t_end = 0.02
    loss = losses.com_position(scene, t_end, component="x")
    value, g = jg.sensitivity(loss, scene, params, state, SOLVER, t_end, wrt=("mu_wall",))
    slides = mu < math.tan(theta) * Q / (1 + Q)
    acc = G * (math.sin(theta) - mu * math.cos(theta)) if slides else G * math.sin(theta) / (1 + Q)
    assert value == pytest.approx(0.5 * acc * t_end ** 2, rel=0.01)
    want = -0.5 * G * math.cos(theta) * t_end ** 2 if slides else 0.0
    assert g["mu_wall"] == pytest.approx(want, rel=0.03, abs=1e-3 * 0.5 * G * t_end ** 2)


def small_pile(seed=0):
    """11 spheres in rows of 4, 3, 4 (a loose triangular packing) in a channel 4.2 d wide,
    falling with the bottom gone, with random velocities of 0.1 m/s: they meet the walls."""
    rng = np.random.default_rng(seed)
    d, a = 2 * R, 1.03 * 2 * R
    x = np.array([[0.55 * d + (k + 0.5 * (row % 2)) * a, 0.6 * d + 0.9 * d * row]
                  for row, width in enumerate((4, 3, 4)) for k in range(width)])
    n = len(x)
    scene = jg.Scene(radius=jnp.full(n, R), mass=jnp.full(n, 1e-6), walls=jg.Walls(left=0.0, right=4.2 * d),
                     gravity=(0.0, -G))
    v = rng.normal(0, 0.1, (n, 2))
    return scene, jg.State(jnp.asarray(x), jnp.asarray(v), jnp.zeros(n))


PILE_PARAMS = jg.Params(eps=0.9, mu=0.5, beta0=0.2, mu_wall=0.5)


@pytest.mark.slow
def test_pile_gradient_matches_central_differences_at_a_smooth_point(x64):
    scene, state = small_pile()
    loss = losses.com_height(scene, [2e-3, 4e-3])
    rep = jg.sensitivity.check(loss, scene, PILE_PARAMS, state, SOLVER, 4e-3, wrt=("mu_wall", "eps", "v0"),
                               every=1e-3, h=1e-4, rtol=0.03)
    print(rep)
    assert rep.ok, str(rep)
    assert abs(rep["mu_wall"].grad) > 1e-6        # the wall friction brakes the fall


@pytest.mark.slow
def test_ensemble_gradient_is_the_mean_of_each_members_gradient_and_forward_mode_agrees():
    members = [small_pile(seed=s)[1] for s in range(3)]
    scene = small_pile()[0]
    loss = losses.com_height(scene, 3e-3)
    kw = dict(wrt=("mu_wall", "eps", "x0"), every=1e-3)
    val, g = jg.sensitivity(loss, scene, PILE_PARAMS, members, SOLVER, 3e-3, ensemble=3, **kw)
    singles = [jg.sensitivity(loss, scene, PILE_PARAMS, m, SOLVER, 3e-3, **kw) for m in members]
    assert val == pytest.approx(np.mean([s[0] for s in singles]), rel=1e-5)
    for name in ("mu_wall", "eps"):
        assert g[name] == pytest.approx(np.mean([s[1][name] for s in singles]), rel=1e-3, abs=1e-9)
    for k, (_, gk) in enumerate(singles):          # the gradient of the mean wrt member k's x0
        np.testing.assert_allclose(g["x0"][k], gk["x0"] / 3, rtol=1e-3, atol=1e-6)
    fval, fg = jg.sensitivity(loss, scene, PILE_PARAMS, members[0], SOLVER, 3e-3, wrt=("mu_wall", "eps"),
                              every=1e-3, mode="forward")
    assert fval == pytest.approx(singles[0][0], rel=1e-6)
    for name in ("mu_wall", "eps"):
        assert fg[name] == pytest.approx(singles[0][1][name], rel=1e-3, abs=1e-9)
    # memory policy does not change the gradient
    _, g_plain = jg.sensitivity(loss, scene, PILE_PARAMS, members[0], SOLVER, 3e-3, checkpoint=False, **kw)
    np.testing.assert_allclose(g_plain["x0"], singles[0][1]["x0"], rtol=1e-5, atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("gap", [0.0, 2 * R])      # coincident centres; exactly touching spheres
def test_no_nan_in_the_gradient_at_coincident_or_touching_spheres(gap):
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, 1e-6), walls=jg.Walls(bottom=0.0),
                     gravity=(0.0, -G))
    x = np.array([[1e-3, 2e-3], [1e-3 + gap, 2e-3]])
    state = jg.State(jnp.asarray(x), jnp.asarray(np.array([[0.1, 0.0], [-0.1, 0.0]])), jnp.zeros(2))
    loss = losses.com_height(scene, 1e-4) + losses.com_velocity(scene, 1e-4, component="x")
    val, g = jg.sensitivity(loss, scene, PILE_PARAMS, state, SOLVER, 1e-4, wrt=("mu", "eps", "beta0", "x0", "v0"))
    assert math.isfinite(val)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in g.values()), g


def test_a_gradient_that_is_not_finite_raises_naming_the_fix(one_sphere, monkeypatch):
    # as a float32 backward pass that overflows would give: a finite loss, a NaN gradient
    from jaxgran import _sensitivity
    loss, scene, params, state = one_sphere["problem"]
    prob = _sensitivity.prepare(loss, scene, params, state, SOLVER, T, wrt=WRT)
    real = _sensitivity._reverse
    nan_eps = lambda *a: (lambda val, g, worst: (val, {**g, "eps_wall": jnp.nan * g["eps_wall"]}, worst))(*real(*a))
    monkeypatch.setattr(_sensitivity, "_reverse", nan_eps)
    with pytest.raises(FloatingPointError, match=r"eps_wall is not finite.*float64"):
        prob.evaluate()


def test_a_time_of_impact_far_beyond_the_step_has_a_finite_derivative_in_float32():
    # an approach at 1e-20 m/s: the root c / q lies far beyond any step and is not taken, and
    # its derivative -c / q^2 must not underflow into 0 * inf = NaN in the reverse pass
    import jax
    from jaxgran._solver import _root
    dt = 2e-5

    def taken(b):
        tau = _root(jnp.float32(1e-7), b, jnp.float32(0.0))
        return jnp.where(tau <= dt, tau, 0.0)

    for b in (-1e-20, -1e-10, -1e-3):
        g = jax.grad(taken)(jnp.float32(b))
        assert np.isfinite(g), (b, g)
    # a root inside the step keeps its value and derivative: t = -c / b, dt/db = c / b^2
    assert float(taken(jnp.float32(-0.1))) == pytest.approx(1e-6, rel=1e-6)
    assert float(jax.grad(taken)(jnp.float32(-0.1))) == pytest.approx(1e-5, rel=1e-5)


@pytest.mark.parametrize("mode, compact", [("reverse", 1.0), ("forward", None)])
def test_reverse_mode_solves_dense_unless_told_otherwise(one_sphere, mode, compact):
    # in reverse mode the compact solve's conds cost more than they save (Solver.compact)
    from jaxgran import _sensitivity
    loss, scene, params, state = one_sphere["problem"]
    assert _sensitivity.prepare(loss, scene, params, state, SOLVER, T, wrt=WRT, mode=mode).plan.solver.compact == compact
    told = SOLVER.replace(compact=0.5)
    assert _sensitivity.prepare(loss, scene, params, state, told, T, wrt=WRT, mode=mode).plan.solver.compact == 0.5

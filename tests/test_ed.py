"""The event-driven engine against independent references.

Each physics test compares with a closed form, a conservation law, or the JAX
law ``jaxgran.collision`` (in float64).
"""

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
import jaxgran.ed as ed

G = 9.81
D = 1e-3                         # diameter, m
R = D / 2
MASS = 2500.0 * np.pi * D**3 / 6  # 1 mm glass bead, kg


def scene_of(n, walls=jg.Walls(), gravity=(0.0, 0.0), radius=R, mass=MASS):
    return jg.Scene(radius=np.full(n, radius) if np.isscalar(radius) else np.asarray(radius, float),
                    mass=np.full(n, mass) if np.isscalar(mass) else np.asarray(mass, float),
                    walls=walls, gravity=gravity, q=0.4)


def state_of(x, v, omega=None, t=0.0):
    x = np.asarray(x, float)
    return jg.State(x=x, v=np.asarray(v, float), omega=np.zeros(len(x)) if omega is None else
                    np.asarray(omega, float), t=t)


def jax_collision(*args, **kw):
    """jaxgran.collision in float64, as NumPy."""
    with jax.enable_x64(True):
        args = [jnp.asarray(a, dtype=jnp.float64) for a in args]
        return [np.asarray(o) for o in jg.collision(*args, **kw)]


def kinetic_energy(scene, v, omega):
    m, r = np.asarray(scene.mass), np.asarray(scene.radius)
    return 0.5 * np.sum(m * np.sum(v**2, axis=-1), axis=-1) + 0.5 * np.sum(scene.q * m * r**2 * omega**2, axis=-1)


def lattice(nx, ny, a, origin=(0.0, 0.0)):
    """Triangular lattice, rows of nx alternating with nx - 1, lattice constant a."""
    pts = []
    for row in range(ny):
        shift = 0.0 if row % 2 == 0 else a / 2
        pts += [(origin[0] + shift + k * a, origin[1] + row * np.sqrt(3) / 2 * a)
                for k in range(nx - row % 2)]
    return np.array(pts)


# ---------------------------------------------------------------------------------------------
# the collision law

def test_numba_law_equals_jax_law_on_random_collisions():
    rng = np.random.default_rng(1)
    cases = []
    for case in range(300):
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([np.cos(ang), np.sin(ang)]) if case % 10 else np.array([1.0, 0.0])
        v1, v2 = rng.normal(size=2), rng.normal(size=2)
        w1, w2 = rng.normal(scale=2e3, size=2)
        if case % 10 == 0:      # u_t = 0 exactly: beta = beta0
            v1, v2, w1, w2 = np.array([-rng.uniform(0.1, 1), 0.0]), np.zeros(2), 0.0, 0.0
        r1, r2 = rng.uniform(2e-4, 1e-3, size=2)
        m1 = rng.uniform(1e-7, 1e-5)
        m2 = np.inf if case % 4 == 0 else rng.uniform(1e-7, 1e-5)
        if case % 4 == 0:       # a wall
            v2, w2 = np.zeros(2), 0.0
        cases.append((n, v1, w1, v2, w2, r1, r2, m1, m2, rng.uniform(0, 1), rng.uniform(0, 1.5),
                      rng.uniform(-1, 1)))
    want = jax_collision(*[np.array(c) for c in zip(*cases)], q=0.4)   # all cases at once
    for k, case in enumerate(cases):
        got = ed.collide(*case, q=0.4)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w[k], rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(w[k]))))


def _first_contact_by_sampling(dr, dv, da, sigma, s_max, n=20001):
    """First s where |dr + dv s + da s^2 / 2| falls to sigma: a fine grid, then bisection (reference)."""
    gap = (lambda s: np.linalg.norm(dr + dv * s + 0.5 * da * s * s) - sigma)
    s = np.linspace(0.0, s_max, n)
    g = np.linalg.norm(dr[None] + dv[None] * s[:, None] + 0.5 * da[None] * s[:, None] ** 2, axis=1) - sigma
    hit = np.nonzero((g[:-1] > 0) & (g[1:] <= 0))[0]
    if len(hit) == 0:
        return np.inf
    a, b = s[hit[0]], s[hit[0] + 1]
    for _ in range(100):
        m = 0.5 * (a + b)
        a, b = (m, b) if gap(m) > 0 else (a, m)
    return a


def test_contact_time_under_a_relative_acceleration_is_the_first_root_of_the_quartic():
    from jaxgran.ed._roots import pair_closes_accel

    rng = np.random.default_rng(5)
    found = 0
    for case in range(300):
        sigma = D
        ang = rng.uniform(0, 2 * np.pi)
        dr = np.array([np.cos(ang), np.sin(ang)]) * rng.uniform(1.01, 3.0) * sigma
        dv, da = rng.normal(size=2) * 0.05, rng.normal(size=2) * G
        want = _first_contact_by_sampling(dr, dv, da, sigma, 0.05)
        got = pair_closes_accel(*dr, *dv, *da, sigma)
        if np.isinf(want):
            assert got > 0.05 or np.isinf(got), case
        else:
            found += 1
            np.testing.assert_allclose(got, want, rtol=1e-9, err_msg=str(case))
    assert found > 40


def test_touching_pair_under_gravity_difference_meets_again_after_receding_and_now_if_approaching():
    from jaxgran.ed._roots import pair_closes_accel

    # B touching A from above, moving up at u, falling at g relative to A: back at 2 u / g
    u = 0.01
    np.testing.assert_allclose(pair_closes_accel(0.0, D, 0.0, u, 0.0, -G, D), 2 * u / G, rtol=1e-12)
    assert pair_closes_accel(0.0, D, 0.0, -u, 0.0, -G, D) == 0.0


# ---------------------------------------------------------------------------------------------
# single collisions and closed forms

def test_oblique_collision_with_spin_in_free_space_equals_jax_law():
    r = np.array([0.5e-3, 0.7e-3])
    m = np.array([1.3e-6, 3.1e-6])
    x = np.array([[0.0, 0.0], [3e-3, 0.5e-3]])
    v = np.array([[1.0, 0.1], [-0.5, 0.0]])
    w = np.array([300.0, -100.0])
    scene = scene_of(2, radius=r, mass=m)
    params = jg.Params(eps=0.8, mu=0.3, beta0=0.4)
    # contact time: the first root of |dx + dv s| = r1 + r2
    dx, dv, sig = x[0] - x[1], v[0] - v[1], r.sum()
    s_c = min(np.roots([dv @ dv, 2 * dx @ dv, dx @ dx - sig**2]).real)
    xc = x + v * s_c
    n = (xc[0] - xc[1]) / np.linalg.norm(xc[0] - xc[1])
    v1, w1, v2, w2 = jax_collision(n, v[0], w[0], v[1], w[1], r[0], r[1], m[0], m[1], 0.8, 0.3, 0.4, q=0.4)
    t_end = 2 * s_c
    final, rec = ed.simulate(scene, params, state_of(x, v, w), t_end)
    assert rec["info"]["n_collisions"] == 1
    np.testing.assert_allclose(final.v, [v1, v2], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(final.omega, [w1, w2], rtol=1e-12)
    np.testing.assert_allclose(final.x, [xc[0] + v1 * s_c, xc[1] + v2 * s_c], rtol=0, atol=1e-15)


def test_bouncing_ball_apex_heights_fall_as_eps_squared():
    eps, h0 = 0.8, 0.01
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    every = 1e-3
    v0 = np.sqrt(2 * G * h0)
    flights = 2 * v0 / G * eps ** np.arange(1, 11)            # flight k = 1..10 after bounce k
    t_10 = np.sqrt(2 * h0 / G) + flights[:9].sum()             # the 10th bounce
    t_end = every * round((t_10 + flights[9] / 2) / every)
    final, rec = ed.simulate(scene, jg.Params(eps_wall=eps), state_of([[0.0, R + h0]], [[0.0, 0.0]]), t_end,
                             tc=0.0, every=every, record=("states", "impacts"))
    assert rec["info"]["n_wall_collisions"] == 10
    bounces = np.concatenate([[0], np.cumsum(rec["impacts"][:, 0])])   # bounces before each sample
    apex = rec["x"][:, 0, 1] - R + rec["v"][:, 0, 1] ** 2 / (2 * G)      # flight energy / (m g)
    np.testing.assert_allclose(apex, h0 * eps ** (2 * bounces), rtol=1e-9)
    assert set(bounces) == set(range(11))


def test_bouncing_ball_rests_at_the_first_bounce_whose_next_flight_would_be_shorter_than_tc():
    # Bounce k (k >= 1) sends the ball on a flight of 2 eps^k v0 / g; at the first
    # bounce whose flight would be shorter than tc the ball stays on the floor.
    eps, h0, tc, t_end = 0.5, 0.01, 1e-5, 0.5
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    v0 = np.sqrt(2 * G * h0)
    k = 1
    while 2 * eps**k * v0 / G >= tc:
        k += 1
    t_rest = np.sqrt(2 * h0 / G) + 2 * v0 / G * sum(eps**j for j in range(1, k))   # bounce k
    final, rec = ed.simulate(scene, jg.Params(eps_wall=eps), state_of([[0.0, R + h0]], [[0.0, 0.0]]), t_end, tc=tc)
    assert (rec["info"]["n_wall_collisions"], rec["info"]["n_landings"], rec["info"]["n_resting"], rec["info"]["n_tc_collisions"]) == (k, 1, 1, 0)
    np.testing.assert_allclose(final.contacts.t_local[0], t_rest, rtol=1e-12)   # its last event: the landing
    assert final.x[0, 1] == R and np.all(final.v == 0.0)


def test_bouncing_ball_comes_to_rest_at_the_sum_of_its_flights():
    # Launched up from the floor at v0: flights 2 v0 eps^k / g, k = 0, 1, ..., sum 2 v0 / (g (1 - eps)).
    # It rests at the first bounce whose flight would be shorter than tc: at most tc / (1 - eps) early.
    eps, v0, tc = 0.9, 0.5, 1e-5
    total = 2 * v0 / (G * (1 - eps))
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    final, rec = ed.simulate(scene, jg.Params(eps_wall=eps), state_of([[0.0, R]], [[0.0, v0]]), 2 * total, tc=tc)
    t_rest = final.contacts.t_local[0]
    assert total - tc / (1 - eps) < t_rest < total
    assert rec["info"]["n_resting"] == 1 and final.x[0, 1] == R and np.all(final.v == 0.0)


def test_three_spheres_in_1d_tc_makes_a_quick_second_collision_elastic():
    # A hits B (dissipative), then B hits C after gap / v_B: elastic iff that is < tc.
    eps, v, tc = 0.6, 1.0, 1e-5
    vb = v * (1 + eps) / 2
    for gap, elastic in ((0.5 * tc * vb, True), (3 * tc * vb, False)):
        x = [[0.0, 0.0], [2 * D, 0.0], [3 * D + gap, 0.0]]
        t_end = D / v + 1.5 * gap / vb      # before A catches up with B again
        final, rec = ed.simulate(scene_of(3), jg.Params(eps=eps), state_of(x, [[v, 0], [0, 0], [0, 0]]),
                                 t_end, tc=tc)
        e2 = 1.0 if elastic else eps
        want = [v * (1 - eps) / 2, vb * (1 - e2) / 2, vb * (1 + e2) / 2]
        np.testing.assert_allclose(final.v[:, 0], want, rtol=1e-12)
        assert (rec["info"]["n_collisions"], rec["info"]["n_tc_collisions"]) == (2, int(elastic))


def test_tc_model_makes_a_wall_collision_soon_after_a_pair_collision_elastic_then_smooth():
    # A hits a spinning B head-on (friction acts); B reaches the right wall
    # s_wall later.  TC model: (eps_w, beta0_w) -> (1, beta0_w) if s_wall < tc,
    # -> (1, -1) if s_wall < tc_smooth.
    params = jg.Params(eps=0.7, mu=0.4, beta0=0.3, eps_wall=0.5, mu_wall=0.6, beta0_wall=0.1)
    tc, tc_smooth, va, wb = 1e-5, 1e-6, 1.0, 500.0
    a1, aw, b1, bw = jax_collision(np.array([-1.0, 0]), np.array([va, 0]), 0.0, np.zeros(2), wb,
                                   R, R, MASS, MASS, 0.7, 0.4, 0.3)
    for s_wall, e_w, beta_w in ((0.5 * tc_smooth, 1.0, -1.0), (0.3 * tc, 1.0, 0.1), (3 * tc, 0.5, 0.1)):
        scene = scene_of(2, walls=jg.Walls(right=2 * D + R + b1[0] * s_wall))
        b2, bw2, _, _ = jax_collision(np.array([-1.0, 0]), b1, bw, np.zeros(2), 0.0, R, R, MASS, np.inf,
                                      e_w, 0.6, beta_w)
        t_end = D / va + 1.2 * s_wall      # before B, bounced back, meets A again
        final, rec = ed.simulate(scene, params, state_of([[0, 0], [2 * D, 0]], [[va, 0], [0, 0]], [0, wb]),
                                 t_end, tc=tc, tc_smooth=tc_smooth)
        assert (rec["info"]["n_collisions"], rec["info"]["n_wall_collisions"]) == (1, 1)
        np.testing.assert_allclose(final.v, [a1, b2], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(final.omega, [aw, bw2], rtol=1e-12, atol=1e-12)
        assert (rec["info"]["n_tc_collisions"], rec["info"]["n_tc_smooth_collisions"]) == (int(e_w == 1), int(beta_w == -1))


def test_newtons_cradle_passes_the_striker_velocity_down_a_touching_row():
    # Masses of 2^-20 kg make each elastic exchange exact in binary arithmetic;
    # otherwise a residue of ~1e-17 m/s adds extra, vanishing collisions.
    n = 6
    x = np.array([[-3 * D, 0.0]] + [[k * D, 0.0] for k in range(n - 1)])
    v = np.zeros((n, 2))
    v[0, 0] = 0.5
    final, rec = ed.simulate(scene_of(n, mass=2.0**-20), jg.Params(eps=1.0), state_of(x, v), 0.01)
    assert rec["info"]["n_collisions"] == n - 1
    want = np.zeros(n)
    want[-1] = 0.5
    np.testing.assert_allclose(final.v[:, 0], want, rtol=0, atol=1e-15)


def test_collision_count_of_two_balls_and_a_wall_gives_the_digits_of_pi():
    # Galperin's billiard: a ball of mass 100^k m pushes one of mass m against an
    # elastic wall; there are floor(pi 10^k) collisions in all.
    k = 3
    scene = scene_of(2, walls=jg.Walls(left=0.0), mass=[MASS, MASS * 100.0**k])
    x = [[3 * D, 0.0], [6 * D, 0.0]]
    final, rec = ed.simulate(scene, jg.Params(eps=1.0), state_of(x, [[0.0, 0.0], [-0.1, 0.0]]), 1.0)
    assert rec["info"]["n_collisions"] + rec["info"]["n_wall_collisions"] == 3141
    assert 0 <= final.v[0, 0] <= final.v[1, 0]       # the end: nothing will catch up


# ---------------------------------------------------------------------------------------------
# resting contacts (docs/ed-resting.md)

def on_floor(n=1, gravity=(0.0, -G)):
    return scene_of(n, walls=jg.Walls(bottom=0.0), gravity=gravity)


@pytest.mark.parametrize("t_end", [0.002, 0.05, 2.0])
def test_readme_first_example_runs_in_ed_with_the_sphere_resting_on_the_floor(t_end):
    scene = jg.Scene(radius=np.full(2, 5e-4), mass=np.full(2, 1e-3),
                     walls=jg.Walls(left=0.0, right=1e-2, bottom=0.0), gravity=(0.0, -G), q=0.4)
    state = state_of([[3e-3, 5e-4], [3.2e-3, 3e-3]], np.zeros((2, 2)))
    final, rec = ed.simulate(scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state, t_end, every=t_end / 8)
    y0 = rec["x"][:, 0, 1]
    assert np.all((y0 >= 5e-4) & (y0 < 5e-4 + 0.01 * D))   # sphere 0 stays on the floor (sphere 1 lands on it)
    assert rec["info"]["max_overlap"] < 1e-12 * D
    e = kinetic_energy(scene, rec["v"], rec["omega"]) + G * np.sum(scene.mass * rec["x"][..., 1], axis=-1)
    assert np.all(np.diff(e) <= 1e-12 * e[0])          # friction and restitution only dissipate
    if t_end == 0.002:                                   # before sphere 1 lands: 0 rests, 1 falls freely
        np.testing.assert_array_equal(final.x[0], state.x[0])
        np.testing.assert_allclose(final.x[1, 1], 3e-3 - G * t_end**2 / 2, rtol=1e-14)
    if t_end == 2.0:                                     # both at rest on the floor
        assert rec["info"]["n_resting"] == 2 and np.all(final.x[:, 1] == 5e-4) and np.all(final.v[:, 1] == 0.0)


def test_a_sphere_resting_on_the_floor_stays_put_exactly_and_pushes_it_with_its_weight():
    state = state_of([[2e-3, R]], [[0.0, 0.0]])
    final, rec = ed.simulate(on_floor(), jg.Params(), state, 1.0, every=0.25, record=("states", "wall_impulse"))
    np.testing.assert_array_equal(rec["x"][:, 0], np.broadcast_to(state.x[0], (5, 2)))
    assert np.all(rec["v"] == 0.0) and np.all(rec["omega"] == 0.0)
    assert rec["info"]["n_events"] <= 2 and rec["info"]["n_resting"] == 1
    np.testing.assert_allclose(rec["wall_impulse"][:, 2, 1], -MASS * G * 0.25, rtol=1e-14)
    assert np.all(rec["wall_impulse"][:, 2, 0] == 0.0)


def test_a_sphere_sliding_on_a_rough_floor_decelerates_at_mu_g_then_rolls_at_v0_over_1_plus_q():
    mu, v0, q = 0.3, 0.1, 0.4
    t_roll = v0 / ((1 + 1 / q) * mu * G)
    every = t_roll / 8
    final, rec = ed.simulate(on_floor(), jg.Params(mu_wall=mu, beta0_wall=0.5), state_of([[0.0, R]], [[v0, 0.0]]),
                             4 * t_roll, every=every, record=("states", "wall_impulse"))
    t = rec["t"]
    sliding = t <= t_roll
    np.testing.assert_allclose(rec["v"][sliding, 0, 0], v0 - mu * G * t[sliding], rtol=1e-12)
    np.testing.assert_allclose(rec["omega"][sliding, 0], -mu * G * t[sliding] / (q * R), rtol=1e-12)
    x_roll = v0 * t_roll - mu * G * t_roll**2 / 2
    np.testing.assert_allclose(rec["v"][~sliding, 0, 0], v0 / (1 + q), rtol=1e-12)
    np.testing.assert_allclose(rec["omega"][~sliding, 0], -v0 / ((1 + q) * R), rtol=1e-12)
    np.testing.assert_allclose(rec["x"][~sliding, 0, 0], x_roll + v0 / (1 + q) * (t[~sliding] - t_roll), rtol=1e-12)
    assert np.all(rec["x"][:, 0, 1] == R) and np.all(rec["v"][:, 0, 1] == 0.0)
    assert rec["info"]["n_roll_events"] == 1 and rec["info"]["n_wall_collisions"] == 1    # the touch at t = 0
    # friction drags the floor along while the sphere slides (m mu g), not once it rolls
    np.testing.assert_allclose(rec["wall_impulse"][:, 2, 0].sum(), MASS * mu * G * t_roll, rtol=1e-12)


def test_a_sphere_on_a_smooth_floor_slides_freely():
    final, rec = ed.simulate(on_floor(), jg.Params(mu_wall=0.5, beta0_wall=-1.0),
                             state_of([[0.0, R]], [[0.1, 0.0]], [30.0]), 0.5)
    np.testing.assert_allclose(final.x[0], [0.05, R], rtol=1e-14)
    assert np.all(final.v[0] == [0.1, 0.0]) and final.omega[0] == 30.0


@pytest.mark.parametrize("slope, mu", [(0.2, 0.5), (0.6, 0.1)], ids=["rolls", "slides"])
def test_a_sphere_on_an_incline_rolls_at_g_sin_over_1_plus_q_or_slides_at_g_sin_minus_mu_g_cos(slope, mu):
    # gravity tilted by `slope` rad: rolling needs tan(slope) <= (1 + q) mu / q
    q, t_end = 0.4, 0.05
    g = (G * np.sin(slope), -G * np.cos(slope))
    final, rec = ed.simulate(on_floor(gravity=g), jg.Params(mu_wall=mu, beta0_wall=0.2),
                             state_of([[0.0, R]], [[0.0, 0.0]]), t_end)
    rolls = np.tan(slope) <= (1 + q) * mu / q
    a = g[0] / (1 + q) if rolls else g[0] - mu * G * np.cos(slope)
    assert rolls == (slope == 0.2)
    np.testing.assert_allclose(final.v[0], [a * t_end, 0.0], rtol=1e-12)
    np.testing.assert_allclose(final.x[0], [a * t_end**2 / 2, R], rtol=1e-12)
    if rolls:
        np.testing.assert_allclose(final.omega[0], -a * t_end / R, rtol=1e-12)


def test_a_sphere_dropped_onto_a_resting_one_hits_it_at_the_closed_form_time():
    # A rests on the floor at (0, R); B falls from (b, y0) at rest: contact when y_B = R + sqrt(d^2 - b^2)
    b, y0 = 0.3 * D, 3 * D
    t_c = np.sqrt(2 * (y0 - R - np.sqrt(D**2 - b**2)) / G)
    state = state_of([[0.0, R], [b, y0]], np.zeros((2, 2)))
    params = jg.Params(eps=0.8, mu=0.4, beta0=0.1)
    _, rec = ed.simulate(on_floor(2), params, state, t_c * (1 - 1e-9))
    assert rec["info"]["n_collisions"] == 0 and rec["info"]["n_resting"] == 1
    t_end = t_c * (1 + 1e-9)
    final, rec = ed.simulate(on_floor(2), params, state, t_end, record=("states", "wall_impulse"))
    # A, pushed into the floor, bounces off it and meets B again at once: the floor's impulse
    # is what changes the pair's momentum besides gravity
    assert rec["info"]["n_collisions"] >= 1 and rec["info"]["max_overlap"] < 1e-12 * D
    dp = MASS * final.v.sum(axis=0)
    np.testing.assert_allclose(dp, 2 * MASS * np.array([0.0, -G]) * t_end - rec["wall_impulse"].sum(axis=(0, 1)),
                               rtol=1e-12, atol=1e-12 * MASS * G * t_end)
    assert final.v[1, 1] > 0                                 # B bounces


def test_a_sliding_sphere_resumed_mid_slide_ends_bit_for_bit_as_the_uninterrupted_run():
    scene, params = on_floor(), jg.Params(mu_wall=0.3, beta0_wall=0.2)
    state = state_of([[0.0, R]], [[0.1, 0.0]], [50.0])
    whole, _ = ed.simulate(scene, params, state, 2.0**-5)
    first, _ = ed.simulate(scene, params, state, 2.0**-9)
    second, rec = ed.simulate(scene, params, first, 2.0**-5)
    assert rec["info"]["n_roll_events"] == 1 and first.contacts.rest[0] == 2 + 4    # sliding at the break
    for f in dataclasses.fields(ed.EDState):
        assert np.array_equal(getattr(second.contacts, f.name), getattr(whole.contacts, f.name)), f.name


# ---------------------------------------------------------------------------------------------
# many-body runs

def test_elastic_smooth_gas_conserves_energy_over_1e5_collisions_and_becomes_isotropic():
    rng = np.random.default_rng(2)
    nx, ny, a = 20, 20, 2.2 * D
    x = np.array([(a * (i + 0.5) + rng.uniform(-0.5, 0.5) * (a - D),
                   a * (j + 0.5) + rng.uniform(-0.5, 0.5) * (a - D)) for i in range(nx) for j in range(ny)])
    n = len(x)
    v = np.zeros((n, 2))
    v[:, 0] = rng.normal(size=n)                         # all energy in x
    scene = scene_of(n, walls=jg.Walls(left=0.0, right=nx * a, bottom=0.0, top=ny * a))
    params = jg.Params(eps=1.0, mu=0.5, beta0=-1.0)      # beta0 = -1: smooth
    t_end, every = 1.0, 0.005
    final, rec = ed.simulate(scene, params, state_of(x, v), t_end, every=every)
    assert rec["info"]["n_collisions"] >= 1e5
    e = kinetic_energy(scene, rec["v"], rec["omega"])
    np.testing.assert_allclose(e, e[0], rtol=1e-10)
    late = rec["v"][len(e) // 2:]
    vx2, vy2 = np.mean(late[..., 0] ** 2), np.mean(late[..., 1] ** 2)
    assert abs(vx2 / vy2 - 1) < 0.03


def settling_pile():
    """A dense frictional lattice (gaps 0.01 d) under gravity, on a floor, preset (b)."""
    a = D * 1.01
    x = lattice(10, 16, a, origin=(R + 0.0025 * D, R + 0.01 * D))
    v = np.random.default_rng(3).normal(size=x.shape) * 0.05
    scene = scene_of(len(x), walls=jg.Walls(left=0.0, right=9 * a + D + 0.005 * D, bottom=0.0),
                     gravity=(0.0, -G))
    return scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state_of(x, v)


def assert_no_overlap(rec, n):
    assert rec["info"]["max_overlap"] < 1e-9 * D
    for xs in rec["x"]:   # independently: all pairs at every output time
        dist = np.linalg.norm(xs[:, None] - xs[None], axis=-1) + np.eye(n)
        assert dist.min() > D * (1 - 1e-9)
        assert xs[:, 1].min() > R * (1 - 1e-9)


def test_dense_frictional_lattice_settling_on_a_floor_never_overlaps():
    scene, params, state = settling_pile()
    # tc_smooth = tc: every TC collision dissipation-free, which keeps the resting pile cheap
    final, rec = ed.simulate(scene, params, state, 0.05, every=1e-3, tc=1e-5, tc_smooth=1e-5)
    assert rec["info"]["n_collisions"] > 1e5
    assert_no_overlap(rec, scene.n)


@pytest.mark.slow
def test_frictional_pile_settling_on_a_floor_does_not_collapse_with_the_default_tc_model():
    # With friction kept in every TC collision (no smooth core) this pile collapsed at t = 0.021 s.
    scene, params, state = settling_pile()
    final, rec = ed.simulate(scene, params, state, 0.05, every=5e-3)
    assert rec["info"]["n_tc_smooth_collisions"] > 0
    assert_no_overlap(rec, scene.n)


def test_falling_pile_momentum_changes_by_gravity_and_wall_impulses():
    a = D * 1.01
    x = lattice(8, 10, a, origin=(R + 0.0025 * D, R))
    n = len(x)
    rng = np.random.default_rng(4)
    v = rng.normal(size=(n, 2)) * 0.05
    scene = scene_of(n, walls=jg.Walls(left=0.0, right=7 * a + D + 0.005 * D), gravity=(0.0, -G))
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    t_end = 0.1
    final, rec = ed.simulate(scene, params, state_of(x, v), t_end, every=0.01,
                             record=("states", "wall_impulse", "impulse", "impacts"))
    assert final.x[:, 1].max() < x[:, 1].min()            # fell out of its own height, no floor
    dp = MASS * (final.v - v).sum(axis=0)
    want = n * MASS * np.array([0.0, -G]) * t_end - rec["wall_impulse"].sum(axis=(0, 1))
    np.testing.assert_allclose(dp, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert rec["wall_impulse"][:, 2:].sum() == 0.0           # no floor, no ceiling
    assert rec["impacts"].sum() == 2 * rec["info"]["n_collisions"] + rec["info"]["n_wall_collisions"]
    assert rec["info"]["n_cell_crossings"] > n * 10
    assert rec["info"]["max_overlap"] < 1e-9 * D


def test_free_fall_without_walls_follows_the_parabola_through_many_cells():
    x = np.array([[0.0, 0.0], [5 * D, 0.0], [-5 * D, 1 * D]])
    v = np.array([[0.0, 0.0], [0.1, 0.5], [-0.2, -0.3]])
    scene = scene_of(3, gravity=(1.0, -G))
    t0, t_end, every = 0.25, 0.35, 0.005
    final, rec = ed.simulate(scene, jg.Params(), state_of(x, v, t=t0), t_end, every=every)
    t = rec["t"][:, None, None] - t0
    g = np.array([1.0, -G])
    np.testing.assert_allclose(rec["t"], t0 + np.arange(21) * every, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rec["x"], x + v * t + 0.5 * g * t**2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(final.v, v + g * (t_end - t0), rtol=1e-14)
    assert rec["info"]["n_collisions"] == 0 and rec["info"]["n_cell_crossings"] > 3 * 40


# ---------------------------------------------------------------------------------------------
# records

def test_bouncing_ball_records_impulses_on_the_floor_and_counts_per_bin():
    eps, h0 = 0.7, 0.005
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    v0 = np.sqrt(2 * G * h0)
    t1 = np.sqrt(2 * h0 / G)
    t_end, every = 0.15, 0.01       # before the Zeno point at 0.18 s
    final, rec = ed.simulate(scene, jg.Params(eps_wall=eps), state_of([[0.0, R + h0]], [[0.0, 0.0]]), t_end,
                             every=every, record=("impacts", "impulse", "wall_impulse"), tc=0.0)
    bounce_t = t1 + np.concatenate([[0], np.cumsum(2 * v0 * eps ** np.arange(1, 20) / G)])
    bounce_t = bounce_t[bounce_t < t_end]
    dp = MASS * v0 * eps ** np.arange(len(bounce_t)) * (1 + eps)     # |dP_n| of each bounce
    bins = np.floor(bounce_t / every).astype(int)
    want_impacts = np.bincount(bins, minlength=15)
    want_impulse = np.bincount(bins, weights=dp, minlength=15)
    assert rec["t_bins"].shape == (16,) and "x" not in rec
    np.testing.assert_array_equal(rec["impacts"][:, 0], want_impacts)
    np.testing.assert_allclose(rec["impulse"][:, 0], want_impulse, rtol=1e-12)
    np.testing.assert_allclose(rec["wall_impulse"][:, 2, 1], -want_impulse, rtol=1e-12)   # pushed down
    assert np.all(rec["wall_impulse"][:, [0, 1, 3]] == 0) and np.all(rec["wall_impulse"][:, 2, 0] == 0)


def test_without_every_the_run_is_one_interval_as_in_the_cd_engine():
    final, rec = ed.simulate(scene_of(1), jg.Params(), state_of([[0.0, 0.0]], [[1.0, 0.0]]), 0.3,
                             record=("states", "impacts"))
    np.testing.assert_array_equal(rec["t"], [0.0, 0.3])
    np.testing.assert_array_equal(rec["t_bins"], [0.0, 0.3])
    assert rec["x"].shape == (2, 1, 2) and rec["impacts"].shape == (1, 1)
    np.testing.assert_allclose(rec["x"], [[[0.0, 0.0]], [[0.3, 0.0]]], atol=1e-16)
    np.testing.assert_array_equal(rec["x"][-1], final.x)
    assert float(final.t) == 0.3 and isinstance(final.contacts, ed.EDState)


def test_a_run_of_zero_length_records_the_initial_state_and_no_bins():
    state = state_of([[0.0, 0.0]], [[1.0, 0.0]], t=0.2)
    final, rec = ed.simulate(scene_of(1), jg.Params(), state, 0.2, record=("states", "impulse"))
    np.testing.assert_array_equal(rec["t"], [0.2])
    assert rec["x"].shape == (1, 1, 2) and rec["impulse"].shape == (0, 1)
    np.testing.assert_array_equal(final.x, state.x)


def test_jax_inputs_and_0d_params_run_like_numpy_and_floats():
    scene = scene_of(2, walls=jg.Walls(left=0.0), gravity=(0.0, -G))
    state = state_of([[2 * D, 0.0], [4 * D, 0.3 * D]], [[-0.5, 0.2], [-1.0, 0.0]], [10.0, 0.0])
    floats = jg.Params(eps=0.8, mu=0.3, beta0=0.1, eps_wall=0.6)
    zero_d = jg.Params(**{f: jnp.asarray(getattr(floats, f)) for f in ("eps", "mu", "beta0", "eps_wall",
                                                                       "mu_wall", "beta0_wall")})
    jax_scene = scene.replace(radius=jnp.asarray(scene.radius), mass=jnp.asarray(scene.mass))
    jax_state = jg.State(x=jnp.asarray(state.x), v=jnp.asarray(state.v), omega=jnp.asarray(state.omega),
                         t=jnp.asarray(0.0))
    a, rec_a = ed.simulate(scene, floats, state, 0.02)
    b, rec_b = ed.simulate(jax_scene, zero_d, jax_state, 0.02)
    assert rec_a["info"]["n_collisions"] + rec_a["info"]["n_wall_collisions"] >= 3
    np.testing.assert_allclose(b.x, a.x, rtol=1e-6)   # float32 inputs: equal up to their rounding
    np.testing.assert_allclose(b.v, a.v, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# inelastic collapse and bad input

def test_without_tc_a_ball_on_a_floor_ends_in_inelastic_collapse_error():
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    with pytest.raises(ed.InelasticCollapseError, match=r"particle 0 .* bottom wall"):
        ed.simulate(scene, jg.Params(eps_wall=0.5), state_of([[0.0, R + 0.01]], [[0.0, 0.0]]), 1.0, tc=0.0)


def test_collapse_error_names_the_particles_the_rate_and_the_tc_fix_but_not_eps_0():
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    with pytest.raises(ed.InelasticCollapseError) as err:
        ed.simulate(scene, jg.Params(eps_wall=0.9), state_of([[0.0, R + 0.01]], [[0.0, 0.0]]), 10.0, tc=0.0)
    msg = str(err.value)
    for part in ("particle 0", "bottom wall", "per second", "TC model (tc > 0"):
        assert part in msg, part
    assert "eps = 0" not in msg


@pytest.mark.parametrize("tc", [1e-5, 0.0])
def test_a_plastic_ball_rests_on_the_floor_from_its_first_impact(tc):
    h0 = 0.01
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    final, rec = ed.simulate(scene, jg.Params(eps_wall=0.0), state_of([[0.0, R + h0]], [[0.0, 0.0]]), 1.0, tc=tc)
    assert rec["info"]["n_wall_collisions"] == 1 and rec["info"]["n_resting"] == 1
    np.testing.assert_allclose(final.contacts.t_local[0], np.sqrt(2 * h0 / G), rtol=1e-12)
    assert final.x[0, 1] == R and np.all(final.v == 0.0)


def test_max_events_stops_the_run_with_an_error():
    scene = scene_of(1, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    with pytest.raises(ed.EventLimitError, match="max_events"):
        ed.simulate(scene, jg.Params(eps_wall=1.0), state_of([[0.0, R + 0.01]], [[0.0, 0.0]]), 10.0,
                    max_events=50)


def _good():
    return scene_of(2, walls=jg.Walls(left=-1.0)), jg.Params(eps=0.5), state_of([[0, 0], [3 * D, 0]], np.zeros((2, 2)))


@pytest.mark.parametrize("change, match", [
    (lambda s, p, x: (s, p.replace(eps=1.5), x), r"Params\.eps "),
    (lambda s, p, x: (s, p.replace(mu_wall=-0.1), x), r"Params\.mu_wall"),
    (lambda s, p, x: (s, p.replace(beta0=2.0), x), r"Params\.beta0"),
    (lambda s, p, x: (s.replace(radius=np.array([R, -R])), p, x), r"Scene\.radius"),
    (lambda s, p, x: (s.replace(mass=np.array([MASS, np.inf])), p, x), r"Scene\.mass"),
    (lambda s, p, x: (s.replace(gravity=(0.0, np.nan)), p, x), r"Scene\.gravity"),
    (lambda s, p, x: (s.replace(q=0.0), p, x), r"Scene\.q"),
    (lambda s, p, x: (s, p, x.replace(x=np.zeros((3, 2)))), r"State\.x"),
    (lambda s, p, x: (s, p, x.replace(v=np.full((2, 2), np.nan))), r"State\.v"),
    (lambda s, p, x: (s, p, x.replace(omega=np.zeros(3))), r"State\.omega"),
    (lambda s, p, x: (s, p, x.replace(x=np.array([[-2.0, 0], [0, 0]]))), r"Walls\.left"),
    (lambda s, p, x: (s.replace(walls=jg.Walls(left=1.0, right=0.0)), p, x), r"Walls\.left must be < "),
    (lambda s, p, x: (s, p.replace(eps=np.array([0.5, 0.6])), x), r"one parameter set.*Params\.eps"),
], ids=["eps", "mu_wall", "beta0", "radius", "mass", "gravity", "q", "x", "v", "omega", "outside-wall",
        "walls-order", "batched-params"])
def test_bad_input_raises_value_error_naming_the_field(change, match):
    with pytest.raises(ValueError, match=match):   # Params out of range raise at construction
        scene, params, state = change(*_good())
        ed.simulate(scene, params, state, 0.1)


@pytest.mark.parametrize("kw, match", [
    (dict(t_end=-1.0), "t_end must be >="),
    (dict(tc=-1e-5), "tc"),
    (dict(tc=float("nan")), "tc"),
    (dict(tc=1e-5, tc_smooth=2e-5), "tc_smooth"),
    (dict(every=0.03), "every"),
    (dict(every=-0.1), "every"),
    (dict(record=("states", "pressure")), "unknown record"),
    (dict(max_events=-1), "max_events"),
])
def test_bad_run_settings_raise_value_error(kw, match):
    scene, params, state = _good()
    kw = dict(dict(t_end=0.1), **kw)
    with pytest.raises(ValueError, match=match):
        ed.simulate(scene, params, state, kw.pop("t_end"), **kw)


def test_jaxgran_and_the_ed_checkpoint_type_import_without_numba():
    code = ("import sys, jaxgran; assert 'numba' not in sys.modules; from jaxgran.ed import EDState; "
            "assert 'numba' not in sys.modules; from jaxgran.ed import simulate; assert 'numba' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------------------------
# checkpoint and resume

EVERY = 2.0**-10          # s: a binary fraction, so that 0 + k every and T1 + j every are the same numbers
T1, T2 = 12 * EVERY, 24 * EVERY
ALL_RECORDS = ("states", "impacts", "impulse", "wall_impulse")


def dense_box():
    """57 spheres 0.01 d apart in a box with a floor, gravity, friction; the TC model is active."""
    a = D * 1.01
    x = lattice(10, 6, a, origin=(R + 0.002 * D, R + 0.002 * D))
    v = np.random.default_rng(7).normal(size=(len(x), 2)) * 0.1
    scene = scene_of(len(x), walls=jg.Walls(left=0.0, right=9 * a + D + 0.004 * D, bottom=0.0), gravity=(0.0, -G))
    return scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state_of(x, v)


@pytest.fixture(scope="module")
def resumed():
    """(uninterrupted 0 -> T2, first leg 0 -> T1, second leg T1 -> T2): (final, records) each."""
    scene, params, state = dense_box()
    whole = ed.simulate(scene, params, state, T2, every=EVERY, record=ALL_RECORDS)
    first = ed.simulate(scene, params, state, T1, every=EVERY, record=ALL_RECORDS)
    second = ed.simulate(scene, params, first[0], T2, every=EVERY, record=ALL_RECORDS)
    return whole, first, second


def test_a_run_resumed_from_its_final_state_ends_bit_for_bit_where_the_uninterrupted_run_ends(resumed):
    (whole, _), _, (second, rec) = resumed
    assert rec["info"]["n_collisions"] > 1000 and rec["info"]["n_wall_collisions"] > 100 and rec["info"]["n_tc_collisions"] > 100
    for f in ("x", "v", "omega", "t"):
        assert np.array_equal(getattr(second, f), getattr(whole, f)), f
    for f in dataclasses.fields(ed.EDState):    # and the engine is in the same state, event queue included
        assert np.array_equal(getattr(second.contacts, f.name), getattr(whole.contacts, f.name)), f.name


def test_an_ed_checkpoint_file_resumes_bit_for_bit(resumed, tmp_path):
    """The first leg's state through ``io.save_checkpoint``/``load_checkpoint`` (npz, no pickle)."""
    from jaxgran import io

    (whole, _), (first, _), _ = resumed
    path = io.save_checkpoint(tmp_path / "ed.npz", first)
    loaded, _ = io.load_checkpoint(path)
    assert isinstance(loaded.contacts, ed.EDState)
    scene, params, _ = dense_box()
    final, _ = ed.simulate(scene, params, loaded, T2, every=EVERY, record=ALL_RECORDS)
    for f in ("x", "v", "omega"):
        assert np.array_equal(getattr(final, f), getattr(whole, f)), f


def test_a_resumed_run_records_bit_for_bit_what_the_uninterrupted_run_records_after_t1(resumed):
    (_, whole), _, (_, rec) = resumed
    k1 = round(T1 / EVERY)
    assert rec["t"][0] == T1
    for name in ("t", "x", "v", "omega", "t_bins", "impacts", "impulse", "wall_impulse"):
        assert np.array_equal(rec[name], whole[name][k1:]), name


def test_a_restart_without_the_checkpoint_departs_from_the_uninterrupted_run(resumed):
    # what the checkpoint carries: predicting every event afresh at T1 changes round-off, then the run
    (whole, _), (first, _), _ = resumed
    scene, params, _ = dense_box()
    fresh, _ = ed.simulate(scene, params, first.replace(contacts=None), T2)
    assert not np.array_equal(fresh.x, whole.x)


@pytest.mark.parametrize("change, match", [
    (lambda s, x: (s, x.replace(x=x.x + np.array([1e-12, 0.0]))), r"State\.x differs"),
    (lambda s, x: (s, x.replace(v=x.v * (1 + 1e-15))), r"State\.v differs"),
    (lambda s, x: (s, x.replace(t=x.t + 1e-9)), r"EDState at t ="),
    (lambda s, x: (s.replace(radius=s.radius * 0.99), x), r"Scene\.radius"),
    (lambda s, x: (s.replace(walls=jg.Walls(left=0.0, right=s.walls.right)), x), r"walls"),
    (lambda s, x: (scene_of(3), state_of(x.x[:3], x.v[:3], t=x.t).replace(contacts=x.contacts)), r"N = 57"),
], ids=["x", "v", "t", "radius", "walls", "n"])
def test_resuming_from_an_ed_state_of_another_state_raises_value_error(resumed, change, match):
    _, (first, _), _ = resumed
    scene, params, _ = dense_box()
    scene, state = change(scene, first)
    with pytest.raises(ValueError, match=match):
        ed.simulate(scene, params, state, T2)

"""Contact dynamics against closed forms, the impulse law and conservation laws."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg

R, M, G = 5e-4, 1e-3, 9.81


def one_ball(x, v, omega=0.0, walls=jg.Walls(bottom=0.0), gravity=(0.0, -G)):
    scene = jg.Scene(radius=jnp.array([R]), mass=jnp.array([M]), walls=walls, gravity=gravity)
    return scene, jg.State(jnp.array([x]), jnp.array([v]), jnp.array([omega]))


def hex_rows(nx, ny, d, gap=0.0):
    a = d + gap
    pts = [(d / 2 + k * a + (a / 2 if j % 2 else 0.0), d / 2 + j * a * np.sqrt(3) / 2)
           for j in range(ny) for k in range(nx - (j % 2))]
    return np.array(pts)


def test_oblique_spinning_pair_gets_the_outcome_of_collision(x64):
    scene = jg.Scene(radius=jnp.array([R, 0.7 * R]), mass=jnp.array([M, 2 * M]), gravity=(0.0, 0.0))
    x = np.array([[0.0, 0.0], [1.7 * R + 1e-5, 3e-4]])
    v = np.array([[0.5, 0.1], [-0.3, 0.0]])
    w = np.array([100.0, -50.0])
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    t_end = 1e-4
    fin, _ = jg.simulate(scene, params, jg.State(jnp.array(x), jnp.array(v), jnp.array(w)),
                         jg.Solver(dt=1e-6, sweeps=4, kernel="xla"), t_end)   # float64: docs/testing.md
    # exact contact instant and normal of the straight-line approach
    d0, u, reach = x[0] - x[1], v[0] - v[1], 1.7 * R
    a, b, c = u @ u, 2 * d0 @ u, d0 @ d0 - reach ** 2
    tc = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    n = (d0 + u * tc) / reach
    ref = jg.collision(jnp.array(n), jnp.array(v[0]), w[0], jnp.array(v[1]), w[1], R, 0.7 * R, M, 2 * M,
                       0.9, 0.5, 0.2)
    got = (fin.v[0], fin.omega[0], fin.v[1], fin.omega[1])
    for g, r in zip(got, ref):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-9, atol=1e-9 * np.abs(np.asarray(r)).max())
    x1_end = x[0] + v[0] * tc + np.asarray(ref[0]) * (t_end - tc)
    np.testing.assert_allclose(np.asarray(fin.x[0]), x1_end, rtol=0, atol=1e-12)


def apexes(y):
    return np.array([y[k] for k in range(1, len(y) - 1) if y[k] >= y[k - 1] and y[k] > y[k + 1]])


def test_bouncing_ball_apex_heights_fall_by_eps_squared(precision):
    eps = 0.8
    scene, state = one_ball([0.0, R + 0.01], [0.0, 0.0])
    _, rec = jg.simulate(scene, jg.Params(eps=eps), state, jg.Solver(dt=1e-5, sweeps=2), 0.3, every=1e-5)
    h = apexes(rec["x"][:, 0, 1] - R)[:6]
    assert len(h) == 6
    np.testing.assert_allclose(h[1:] / h[:-1], eps ** 2, rtol=0.01)


def test_bouncing_ball_comes_to_rest_without_jitter_or_sinking(precision):
    scene, state = one_ball([0.0, R + 0.002], [0.0, 0.0])
    fin, rec = jg.simulate(scene, jg.Params(eps=0.5), state, jg.Solver(dt=1e-5, sweeps=2), 0.2, every=1e-3)
    late = rec["x"][-50:, 0, 1] - R
    assert np.all(np.abs(late) < 1e-3 * 2 * R)           # neither sinking nor hovering
    assert np.ptp(late) < 1e-6 * 2 * R                    # no jitter
    assert abs(float(fin.v[0, 1])) < 1e-6


def test_sliding_spinning_sphere_reaches_the_rolling_velocity(precision):
    q, v0, wc0 = 0.4, 0.1, 50.0                          # wc0: clockwise spin, rad/s
    scene, state = one_ball([0.0, R], [v0, 0.0], omega=-wc0)
    fin, _ = jg.simulate(scene, jg.Params(eps=0.5, mu=0.3, beta0=0.2), state, jg.Solver(dt=1e-5, sweeps=2), 0.05)
    v_roll = (v0 + q * R * wc0) / (1 + q)
    np.testing.assert_allclose(float(fin.v[0, 0]), v_roll, rtol=0.01)
    np.testing.assert_allclose(-float(fin.omega[0]) * R, v_roll, rtol=0.01)   # rolling, no slip


@pytest.mark.slow
def test_static_hexagonal_pile_between_walls_stays_at_rest():
    # 10,000 steps of 488 spheres; the default job's twin is the hard case lattice_delta_0
    # (200 touching spheres filling a 20 d box stay put for 0.02 s)
    d = 2 * R
    x = hex_rows(20, 25, d)                               # 488 touching spheres
    n = len(x)
    scene = jg.Scene(radius=jnp.full(n, R), mass=jnp.full(n, M),
                     walls=jg.Walls(left=0.0, right=20 * d, bottom=0.0), gravity=(0.0, -G))
    state = jg.State(jnp.array(x), jnp.zeros((n, 2)), jnp.zeros(n))
    solver = jg.Solver(dt=1e-5, sweeps=20)
    fin, rec = jg.simulate(scene, jg.Params(eps=0.5, mu=0.5, beta0=0.2), state, solver, 0.1,
                           record=("states",), every=0.01)
    ke = 0.5 * M * np.sum(rec["v"] ** 2, axis=(1, 2))
    assert ke[-1] <= ke[1:].max()                         # decays, no growth
    assert ke[-1] < 0.5 * M * n * (G * solver.dt) ** 2 * 100  # at rest: speeds ~ g dt
    assert rec["info"]["max_overlap"] < 1e-3 * d
    assert np.max(np.abs(rec["x"][-1] - x)) < 1e-3 * d


def test_elastic_frictionless_gas_in_a_closed_box_keeps_its_energy():
    d = 2 * R
    x = hex_rows(12, 12, d, gap=1.5 * d)
    n = len(x)
    rng = np.random.default_rng(0)
    v = rng.normal(0, 1.0, (n, 2))
    width, height = 12 * 2.5 * d + d, 12 * 2.5 * d * 0.9 + d
    scene = jg.Scene(radius=jnp.full(n, R), mass=jnp.full(n, M),
                     walls=jg.Walls(left=0.0, right=width, bottom=0.0, top=height), gravity=(0.0, 0.0))
    state = jg.State(jnp.array(x), jnp.array(v), jnp.zeros(n))
    # roomy fixed buffers: sized from the initial lattice the gas regrows them three times, and
    # every regrowth is a program to compile (regrowth is test_contacts' subject)
    solver = jg.Solver(dt=1e-5, sweeps=5, max_neighbors=12, max_per_cell=8, max_colors=16)
    fin, rec = jg.simulate(scene, jg.Params(eps=1.0, mu=0.0), state, solver, 0.015,
                           record=("states", "impacts"), every=0.005)
    assert rec["info"]["regrowths"] == 0
    e = 0.5 * M * np.sum(rec["v"] ** 2, axis=(1, 2))
    assert rec["impacts"].sum() > 10 * n                  # a real gas: many collisions (12 per sphere)
    np.testing.assert_allclose(e, e[0], rtol=0.01)


@pytest.mark.slow   # twin: test_accelerate's test_accelerated_sweeps_stop_early_at_the_tolerance_near_the_solution
def test_tolerance_stops_at_the_first_sweep_whose_largest_correction_is_below_it(x64):
    # a resting pile needs several sweeps to carry its weight: the tolerance run must
    # stop at the first sweep k whose max-norm correction is below tol, and be the
    # k-sweep fixed run exactly (same impulses, same velocities, same residual)
    d = 2 * R
    x = hex_rows(6, 6, d)
    n = len(x)
    scene = jg.Scene(radius=jnp.full(n, R), mass=jnp.full(n, M),
                     walls=jg.Walls(left=0.0, right=6 * d, bottom=0.0), gravity=(0.0, -G))
    state = jg.State(jnp.array(x), jnp.zeros((n, 2)), jnp.zeros(n))
    params = jg.Params(eps=0.5, mu=0.3, beta0=0.1)
    tol = 1e-7
    state = jg.init_contacts(scene, state, jg.Solver(dt=1e-5))
    _, info = jg.step(scene, params, state, jg.Solver(dt=1e-5, sweeps=200, tol=tol))
    k = int(info["sweeps"])
    assert 2 < k < 200 and float(info["residual"]) < tol
    fixed, info_k = jg.step(scene, params, state, jg.Solver(dt=1e-5, sweeps=k))
    _, info_k1 = jg.step(scene, params, state, jg.Solver(dt=1e-5, sweeps=k - 1))
    assert float(info_k1["residual"]) >= tol                 # k - 1 sweeps were not enough
    assert float(info_k["residual"]) == float(info["residual"])
    early, _ = jg.step(scene, params, state, jg.Solver(dt=1e-5, sweeps=200, tol=tol))
    np.testing.assert_array_equal(np.asarray(early.v), np.asarray(fixed.v))
    np.testing.assert_array_equal(np.asarray(early.contacts.pn), np.asarray(fixed.contacts.pn))


def test_float32_positions_accumulate_moves_below_their_resolution():
    # 1e-10 m per step is 1/75 of a float32 ulp at x = 0.1 m: rounded alone, the sphere would never move
    scene = jg.Scene(radius=jnp.array([R]), mass=jnp.array([M]), gravity=(0.0, 0.0))
    state = jg.State(jnp.array([[0.1, 0.0]], jnp.float32), jnp.array([[1e-5, 0.0]], jnp.float32),
                     jnp.array([0.0], jnp.float32))
    fin, _ = jg.simulate(scene, jg.Params(eps=0.5, mu=0.0, beta0=-1.0), state, jg.Solver(dt=1e-5, sweeps=1), 1e-2)
    ulp = float(np.spacing(np.float32(0.1)))
    assert abs(float(fin.x[0, 0]) - (0.1 + 1e-5 * 1e-2)) <= ulp

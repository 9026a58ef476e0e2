"""Accelerated (Nesterov-extrapolated) Gauss-Seidel sweeps: same solution, faster spreading."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import observables as ob
from jaxgran.scenes import zigzag_column

R, M, D, G = 5e-4, 1e-3, 1e-3, 9.81


def test_an_isolated_collision_is_unchanged_by_acceleration(x64):
    scene = jg.Scene(radius=jnp.array([R, 0.7 * R]), mass=jnp.array([M, 2 * M]), gravity=(0.0, 0.0))
    state = jg.State(jnp.array([[0.0, 0.0], [1.7 * R + 1e-5, 3e-4]]), jnp.array([[0.5, 0.1], [-0.3, 0.0]]),
                     jnp.array([100.0, -50.0]))
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    # float64: the vectorised passes, as accelerate's (docs/testing.md)
    plain, _ = jg.simulate(scene, params, state, jg.Solver(dt=1e-6, sweeps=4, kernel="xla"), 1e-4)
    fast, _ = jg.simulate(scene, params, state, jg.Solver(dt=1e-6, sweeps=4, accelerate=True), 1e-4)
    for a, b in ((plain.v, fast.v), (plain.omega, fast.omega)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-15)


def _column_step(sweeps, accelerate):
    """End velocities of one cold-started step of a frictionless resting 30-high column: the
    unique solution of the step's problem, once converged."""
    scene, params, state = zigzag_column(30, mu=0.0, mu_wall=0.0)
    # float64: the vectorised passes, as accelerate's (docs/testing.md)
    solver = jg.Solver(dt=1e-5, sweeps=sweeps, accelerate=accelerate, kernel="xla")
    st, _ = jg.step(scene, params, jg.init_contacts(scene, state, solver), solver)
    return np.asarray(st.v)


@pytest.mark.slow   # twin: test_accelerated_sweeps_get_closer_to_the_solution_in_the_same_sweeps
def test_accelerated_sweeps_converge_to_the_plain_solution(x64):
    plain, fast = _column_step(20000, False), _column_step(20000, True)
    assert np.max(np.abs(fast - plain)) < 1e-9 * G * 1e-5


@pytest.mark.slow   # twin: test_an_isolated_collision_is_unchanged_by_acceleration, test_accelerated_sweeps_stop_early_at_the_tolerance_near_the_solution
def test_accelerated_sweeps_get_closer_to_the_solution_in_the_same_sweeps(x64):
    # measured at 300 sweeps: 3.9e-6 m/s accelerated, 8.1e-5 m/s plain
    ref = _column_step(20000, False)
    err = [np.max(np.abs(_column_step(300, acc) - ref)) for acc in (False, True)]
    assert err[1] < 0.1 * err[0]


def _floor_force(solver, n=300, t_end=0.03):
    scene, params, state = zigzag_column(n, mu_wall=0.0)
    every = 0.01
    _, rec = jg.simulate(scene, params, state, solver, t_end, record=("wall_impulse",), every=every)
    return float(ob.floor_load(rec, scene)[-1]), rec


@pytest.mark.slow
def test_accelerated_sweeps_carry_a_tall_column_that_plain_sweeps_let_sink(x64):
    # 300 high at 12 sweeps: measured floor force / weight 1.000 accelerated, 0.29 plain
    plain, _ = _floor_force(jg.Solver(dt=1e-5, sweeps=12))
    fast, rec = _floor_force(jg.Solver(dt=1e-5, sweeps=12, accelerate=True))
    assert abs(fast - 1) < 0.02 and float(rec["info"]["max_overlap"]) < 0.01 * D
    assert abs(plain - 1) > 0.05


def test_accelerated_sweeps_stop_early_at_the_tolerance_near_the_solution(x64):
    # measured: 1.3e-11 m/s from the converged solution when the last correction is below 1e-12 m/s
    scene, params, state = zigzag_column(30, mu=0.0, mu_wall=0.0)
    solver = jg.Solver(dt=1e-5, sweeps=5000, tol=1e-12, accelerate=True)
    st, info = jg.step(scene, params, jg.init_contacts(scene, state, solver), solver)
    assert int(info["sweeps"]) < 5000 and float(info["residual"]) < 1e-12
    ref = _column_step(20000, False)
    assert np.max(np.abs(np.asarray(st.v) - ref)) < 1e-6 * G * 1e-5

"""The solve over the particles that take part (``Solver.compact``): the same result as
the dense solve, whichever branch a step takes, and nothing dropped."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _active, _step, _solver
from jaxgran.scenes import falling_pile

DT = 2e-5
SOLVER = jg.Solver(dt=DT, sweeps=10, compact=1.0, kernel="xla")   # the small system is the xla kernel's


def prepared(scene, params, state, solver=SOLVER):
    """(start velocities, spins, pair slots, wall slots, warm start) of one step."""
    if state.contacts is None:
        state = jg.init_contacts(scene, state, solver)
    return _prepared(scene, params, state, solver)


@functools.partial(jax.jit, static_argnums=3)     # one program, not hundreds of eager operations
def _prepared(scene, params, state, solver):
    prep = _step.prepare_contacts(scene, params, state, solver, True)
    v0, w0 = _step.start_velocities(scene, state, solver, True, prep)
    return v0, w0, prep.pairs, prep.walls, prep.warm


@jax.jit
def taking_part(args, margin):
    """``_active.taking_part`` of a step's ``prepared`` arguments, screened with ``margin`` m/s."""
    v0, _, pairs, walls, warm = args
    return _active.taking_part(pairs, walls, v0, DT, margin, warm)


def solved(scene, params, args, capacity, margin, solver=SOLVER):
    """(dense solution, ``_active.solve``'s) of one step, compiled as one program."""
    kw = dict(q=scene.q, sweeps=solver.sweeps, tol=0.0, friction=True, relax=solver.overlap_relax, dt=DT)

    @jax.jit
    def both(args, params, mass, radius):
        v0, w0, pairs, walls, warm = args
        dense = _solver.gauss_seidel(v0, w0, pairs, walls, warm, params, mass, radius, **kw)
        small = _active.solve(v0, w0, pairs, walls, warm, params, mass, radius, **kw, capacity=capacity, margin=margin)
        return dense, small
    return both(args, params, scene.mass, scene.radius)


def assert_same(a, b):
    """Equal bit for bit (for solutions: all but ``swept``, the work done)."""
    if isinstance(a, _solver.Solution):
        a, b = a._replace(swept=None), b._replace(swept=None)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@functools.lru_cache(maxsize=None)
def falling_400():
    """A 400-sphere pile as the bottom is removed (lattice start, random velocities)."""
    return falling_pile("b", n=400, relaxed=False)


def test_the_small_system_gives_the_dense_solution_on_a_falling_pile():
    scene, params, state = falling_400()
    args = prepared(scene, params, state)
    part = taking_part(args, 0.01)
    assert 0 < int(jnp.sum(part)) <= 256 < scene.n
    dense, small = solved(scene, params, args, 256, 0.01)
    assert int(small.swept) == 256                     # the small system's answer, no fall-back
    assert_same(dense, small)


def test_more_particles_than_the_capacity_are_solved_dense():
    scene, params, state = falling_400()
    args = prepared(scene, params, state)
    assert int(jnp.sum(taking_part(args, 0.01))) > 4
    dense, small = solved(scene, params, args, 4, 0.01)
    assert int(small.swept) == scene.n
    assert_same(dense, small)


def row_of_three(gap):
    """Sphere 0 strikes sphere 1 at 1 m/s; sphere 2 rests ``gap`` beyond sphere 1, which
    free flight does not close, but sphere 1 after the impact does; sphere 3 rests far away."""
    r = 5e-4
    x = jnp.array([[0.0, 0.0], [2 * r - 1e-9, 0.0], [4 * r + gap, 0.0], [0.0, 10 * r]])
    v = jnp.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    scene = jg.Scene(radius=jnp.full(4, r), mass=jnp.full(4, 1e-3), walls=jg.Walls(), gravity=(0.0, 0.0))
    params = jg.Params(eps=1.0, mu=0.0, beta0=-1.0)
    return scene, params, jg.State(x=x, v=v, omega=jnp.zeros(4))


def test_a_neighbour_struck_within_the_step_is_pulled_into_the_small_system():
    scene, params, state = row_of_three(gap=5e-6)     # 1 m/s closes 5 um in a quarter of a step
    args = prepared(scene, params, state)
    assert np.asarray(taking_part(args, 0.0)).tolist() == [True, True, False, False]
    dense, small = solved(scene, params, args, 3, 0.0)
    assert float(dense.vel[2, 0]) > 0.1                # the blow passes on to sphere 2
    assert int(small.swept) == 3 + 3                   # solved again with sphere 2 in the system
    assert_same(dense, small)


def test_a_neighbour_that_does_not_fit_sends_the_step_to_the_dense_solve():
    scene, params, state = row_of_three(gap=5e-6)
    args = prepared(scene, params, state)
    dense, small = solved(scene, params, args, 2, 0.0)
    assert int(small.swept) == 2 + 4                   # the small system, then the dense solve
    assert_same(dense, small)


def test_a_warm_started_contact_takes_both_its_spheres_into_the_small_system():
    # spheres 1 and 2 at rest 5 um apart (a gap the screen leaves open) with last step's
    # impulse on their contact: the warm start is in both start velocities, and only a solve
    # that holds both spheres may take it back
    scene, params, state = row_of_three(gap=5e-6)
    state = jg.init_contacts(scene, state.replace(v=jnp.zeros((4, 2))), SOLVER)
    c = int(np.nonzero(np.asarray(state.contacts.partner)[:, 1] == 2)[0][0])
    pn = state.contacts.pn.at[c, 1].set(1e-7).at[c, 2].set(1e-7)
    args = prepared(scene, params, state.replace(contacts=dataclasses.replace(state.contacts, pn=pn)))
    assert float(args[4][0][c, 1]) > 0                   # warm-started
    assert np.asarray(taking_part(args, 0.0)).tolist() == [True] * 3 + [False]
    dense, small = solved(scene, params, args, 3, 0.0)
    assert int(small.swept) == 3
    assert_same(dense, small)


@pytest.mark.slow   # two programs of a whole step (~11 s); twin: test_the_small_system_gives_the_dense_solution_on_a_falling_pile
def test_a_run_with_the_small_system_equals_the_dense_run_and_reports_its_work():
    scene, params, state = falling_400()
    runs = [jg.simulate(scene, params, state, SOLVER.replace(compact=f), 4e-3, progress=False) for f in (1.0, 0.5)]
    (dense, rec_dense), (small, rec_small) = runs
    assert_same((dense.x, dense.v, dense.omega), (small.x, small.v, small.omega))
    assert rec_dense["info"]["mean_swept"] == scene.n          # particles swept per step
    assert 0 < rec_small["info"]["mean_swept"] < scene.n


@pytest.mark.slow
def test_the_gradient_through_the_small_system_equals_the_dense_gradient():
    scene, params, state = falling_400()
    state, _ = jg.simulate(scene, params, state, SOLVER, 2e-3, progress=False)   # contacts formed, friction on
    args = prepared(scene, params, state)

    def height(mu_wall, capacity):
        p = params.replace(mu_wall=mu_wall, mu=mu_wall)
        v0, w0, pairs, walls, warm = args
        sol = _active.solve(v0, w0, pairs, walls, warm, p, scene.mass, scene.radius, scene.q, 3, 0.0,
                            True, SOLVER.overlap_relax, DT, capacity=capacity, margin=0.01)
        return jnp.mean(sol.vel[:, 1]) + jnp.mean(sol.omega ** 2)

    g = [jax.grad(height)(jnp.float32(0.5), k) for k in (scene.n, 256)]
    assert float(g[0]) != 0.0
    np.testing.assert_allclose(float(g[1]), float(g[0]), rtol=1e-6)


def test_the_default_capacity_solves_small_scenes_dense():
    assert _active.capacity(None, 400, 20) == 400
    assert _active.capacity(None, 1562, 20) == 640        # 0.4 of the particles, in multiples of 64
    assert _active.capacity(None, 1562, 5) == 1562        # few sweeps: the compilation would not pay
    assert _active.capacity(1.0, 5000, 20) == 5000
    assert _active.capacity(0.5, 100, 5) == 64


@pytest.mark.parametrize("bad, error", [(0.0, ValueError), (1.5, ValueError), (True, TypeError), ("half", TypeError)])
def test_a_bad_compact_fraction_is_rejected_by_name(bad, error):
    with pytest.raises(error, match="compact"):
        jg.Solver(compact=bad)

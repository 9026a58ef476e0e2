"""jaxgran.fit recovers the impulse law's parameters from a synthetic experiment made by
the CD engine itself (reduced size: two spheres; slow).  The bounds on every iterate are
tested in tests/test_sensitivity.py, on the default job's one compiled program."""

import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxgran as jg
from jaxgran import losses

R, G = 5e-4, 9.81
TRUTH = jg.Params(eps=0.9, mu=0.5, beta0=0.2, eps_wall=0.9, mu_wall=0.8, beta0_wall=0.2)


def two_spheres():
    """A sphere launched sliding along a rough floor (mu_wall brakes it) into a resting one
    (eps sets how much of its momentum passes on), which then slides and rolls."""
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, 1e-6), walls=jg.Walls(bottom=0.0), gravity=(0.0, -G))
    state = jg.State(jnp.asarray(np.array([[0.0, R], [3e-3, R]])), jnp.asarray(np.array([[0.3, 0.0], [0.0, 0.0]])),
                     jnp.zeros(2))
    return scene, state


@pytest.mark.slow
def test_fit_recovers_mu_wall_and_eps_from_a_cd_experiment():
    scene, state = two_spheres()
    solver, t_end = jg.Solver(dt=1e-5, sweeps=4), 0.03
    _, exp = jg.simulate(scene, TRUTH, state, solver, t_end, every=1e-3, progress=False)
    loss = losses.trajectory(exp["t"][1:], exp["x"][1:])
    start = TRUTH.replace(mu_wall=0.3, eps=0.97)
    fitted, hist = jg.fit(loss, scene, start, state, solver, t_end, wrt=("mu_wall", "eps"), every=1e-3,
                          optimizer=optax.adam(0.1), steps=60)
    assert fitted.mu_wall == pytest.approx(0.8, rel=0.05)
    assert fitted.eps == pytest.approx(0.9, rel=0.05)
    assert hist["loss"][-1] < 0.01 * hist["loss"][0]
    assert np.all(hist["eps"] <= 1) and np.all(hist["mu_wall"] >= 0)
    assert fitted.mu == TRUTH.mu and fitted.eps_wall == TRUTH.eps_wall     # only wrt moves

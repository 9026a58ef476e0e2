"""jaxgran.ed.sweep: each member equals its single jaxgran.ed.simulate run exactly
(the engine is deterministic), in a thread pool and in the default process pool."""

import concurrent.futures

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import ed, observables, scenes, sweeps

N = 20
T_END, EVERY = 4e-3, 1e-3
OBSERVE = ("states", "com", "wall_impulse", "first_crack")


@pytest.fixture(scope="module")
def pile():
    return scenes.falling_pile("b", n=N, relaxed=False, bottom=True)


def _check_equal_to_single_runs(res, scene, p, state):
    for b in range(res.size):
        params = sweeps.member_params(p, b)
        fin, rec = ed.simulate(scene, params, state, T_END, every=EVERY, record=("states", "wall_impulse"),
                               progress=False)
        np.testing.assert_array_equal(res.observed["x"][b], rec["x"])
        np.testing.assert_array_equal(res.observed["wall_impulse"][b], rec["wall_impulse"])
        np.testing.assert_array_equal(res.final.x[b], fin.x)
        com = observables.centre_of_mass(rec, scene)
        np.testing.assert_allclose(res.observed["com"][b, :, 1], com["z"], rtol=1e-12)


def test_ed_sweep_in_a_thread_pool_equals_single_runs(pile):
    scene, params, state = pile
    p, c = jg.grid(base=params, mu_wall=[0.0, 1.0], eps=[0.7, 0.95])
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        res = ed.sweep(scene, (p, c), state, T_END, every=EVERY, observe=OBSERVE, executor=pool, progress=False)
    assert res.size == 4 and res.info["engine"] == "ed"
    np.testing.assert_array_equal(res.t, np.linspace(0, T_END, 5))
    assert res.observed["first_crack"].shape == (4,)
    assert not np.array_equal(res.observed["x"][0], res.observed["x"][3])
    _check_equal_to_single_runs(res, scene, p, state)
    with pytest.raises(TypeError, match="executor"):
        ed.sweep(scene, (p, c), state, T_END, executor="pool")


@pytest.mark.slow   # spawns worker processes that import jax and load numba (~20 s)
def test_ed_sweep_in_the_default_process_pool_equals_single_runs(pile):
    scene, params, state = pile
    p, c = jg.grid(base=params, eps=[0.7, 0.95])
    res = ed.sweep(scene, (p, c), state, T_END, every=EVERY, observe=OBSERVE, progress=False)
    _check_equal_to_single_runs(res, scene, p, state)


def test_ed_sweep_with_seeds_puts_the_seed_into_coords(pile):
    scene, params, _ = pile
    states = sweeps.seed_states([3, 4], "b", n=N, relaxed=False, bottom=True)
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        res = ed.sweep(scene, jg.grid(base=params, eps=[0.9]), states, T_END, seeds=[3, 4], observe="com",
                       executor=pool, progress=False)
    np.testing.assert_array_equal(res.coords["seed"], [3, 4])
    assert list(res.observed) == ["com"]                     # only what was asked is kept
    assert res.sel(seed=4).observed["com"].shape == (1, 2, 2)
    assert not np.array_equal(res.observed["com"][0], res.observed["com"][1])

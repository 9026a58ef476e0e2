"""jaxgran.losses: the JAX observables agree with jaxgran.observables on a run, and the
losses measure what they say."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran.ed
from jaxgran import losses
from jaxgran import observables as ob
from jaxgran.records import MissingRecordError
from jaxgran.scenes import falling_pile

T_END = 0.02


@pytest.fixture(scope="module")
def run():
    """The paper's pile, 120 spheres, falling for 20 ms in the event-driven engine (the run
    tests/test_figures.py makes: no JAX program to compile, numba's is shared)."""
    scene, params, state = falling_pile("b", n=120, bottom=False)
    _, rec = jaxgran.ed.simulate(scene, params, state, T_END, every=1e-3, progress=False,
                                 record=("states", "impacts", "impulse", "wall_impulse"))
    return scene, rec


def as_jax(rec):
    return {k: (jnp.asarray(v) if k not in ("t", "t_bins", "info") else v) for k, v in rec.items()}


def test_centre_of_mass_matches_the_observable(run):
    scene, rec = run
    ref = ob.centre_of_mass(rec, scene)
    got = losses.centre_of_mass(as_jax(rec), scene)
    for key in ("x", "z", "v_x", "v_z"):
        np.testing.assert_allclose(np.asarray(got[key]), ref[key], rtol=1e-5, atol=1e-6 * np.abs(ref[key]).max())


def test_kinetic_and_pressure_profiles_match_the_observables_on_the_same_layers(run):
    scene, rec = run
    edges, kin, count = ob.kinetic_profile(rec, 5e-3, dz=2e-3)
    got, n = losses.kinetic_profile(as_jax(rec), 5e-3, edges)
    np.testing.assert_array_equal(np.asarray(n), count)
    assert count.sum() == 120 and (count == 0).sum() < len(count)
    np.testing.assert_allclose(np.asarray(got)[count > 0], kin[count > 0], rtol=1e-5)
    assert np.all(np.asarray(got)[count == 0] == 0)                 # empty layers: 0, not NaN
    edges, pp = ob.pressure_profile(rec, 2e-3, window=5e-3, dz=1.5e-3, scene=scene)
    assert pp.sum() > 0
    got = losses.pressure_profile(as_jax(rec), 2e-3, 5e-3, edges)
    np.testing.assert_allclose(np.asarray(got), pp, rtol=1e-5, atol=1e-12)


def test_wall_impulse_and_the_loss_values(run):
    scene, rec = run
    jrec = as_jax(rec)
    wi = losses.wall_impulse_sum(jrec, "right", 2e-3, 7e-3)
    np.testing.assert_allclose(np.asarray(wi), rec["wall_impulse"][2:7, 1].sum(0), rtol=1e-6)
    assert float(wi[1]) < 0 < float(wi[0])              # the falling spheres drag the right wall down, push it out
    p = float(losses.wall_impulse("right", 2e-3, 7e-3)(jrec))
    assert p == pytest.approx(float(wi[1]))
    assert float(losses.wall_impulse("right", 2e-3, 7e-3, target=p + 1e-6)(jrec)) == pytest.approx(1e-12, rel=1e-3)
    z = ob.centre_of_mass(rec, scene)["z"]
    h = losses.com_height(scene, [3e-3, 6e-3])
    assert h.record == ("states",) and h.units == "m"
    assert float(h(jrec)) == pytest.approx((z[3] + z[6]) / 2, rel=1e-6)
    e = losses.com_height(scene, [3e-3, 6e-3], target=[z[3] + 1e-4, z[6] - 2e-4])
    assert float(e(jrec)) == pytest.approx((1e-8 + 4e-8) / 2, rel=1e-3)
    both = e + 2.0 * losses.wall_impulse("right", 2e-3, 7e-3)
    assert both.record == ("states", "wall_impulse")
    assert float(both(jrec)) == pytest.approx(float(e(jrec)) + 2 * p, rel=1e-6)
    edges, kin, _ = ob.kinetic_profile(rec, 5e-3, dz=2e-3)
    assert float(losses.kinetic_profile_error(5e-3, edges, kin)(jrec)) == pytest.approx(0, abs=1e-12)


def test_bad_inputs_name_what_is_wrong(run):
    scene, rec = run
    with pytest.raises(ValueError, match="not an output time"):
        losses.com_height(scene, 3.3e-3)(as_jax(rec))
    with pytest.raises(ValueError, match="wall"):
        losses.wall_impulse("floor", 0.0, 1e-3)
    with pytest.raises(ValueError, match="component"):
        losses.com_velocity(scene, 1e-3, component="q")
    with pytest.raises(ValueError, match="target has shape"):
        losses.com_height(scene, [1e-3, 2e-3], target=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="edges"):
        losses.kinetic_profile_error(1e-3, [0.0, 2e-3, 1e-3], [1.0, 1.0])
    with pytest.raises(MissingRecordError):
        losses.wall_impulse("bottom", 0.0, 1e-3)({"t_bins": rec["t_bins"]})

"""Bad input gets a clear ValueError/TypeError naming the field and its range."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg


def ok():
    scene = jg.Scene(radius=jnp.full(2, 5e-4), mass=jnp.full(2, 1e-3), walls=jg.Walls(left=0.0, right=1e-2))
    state = jg.State(jnp.array([[2e-3, 1e-3], [5e-3, 1e-3]]), jnp.zeros((2, 2)), jnp.zeros(2))
    return scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state, jg.Solver(dt=1e-5, sweeps=2)


def run(scene=None, params=None, state=None, solver=None, t_end=1e-4):
    s, p, st, so = ok()
    return jg.simulate(scene or s, params or p, state or st, solver or so, t_end)


@pytest.mark.parametrize("field,value", [("eps", 1.5), ("eps", -0.1), ("eps_wall", 2.0), ("mu", -0.1),
                                         ("mu_wall", -1.0), ("beta0", 1.2), ("beta0_wall", -1.5),
                                         ("eps", float("nan"))])
def test_parameter_out_of_range_is_named(field, value):
    with pytest.raises(ValueError, match=field):   # at construction
        ok()[1].replace(**{field: value})


def test_nonpositive_radius_is_named():
    scene = ok()[0].replace(radius=jnp.array([5e-4, 0.0]))
    with pytest.raises(ValueError, match="radius"):
        run(scene=scene)


def test_nonpositive_mass_is_named():
    scene = ok()[0].replace(mass=jnp.array([1e-3, -1.0]))
    with pytest.raises(ValueError, match="mass"):
        run(scene=scene)


def test_nan_in_the_state_is_named():
    state = ok()[2]
    with pytest.raises(ValueError, match="State.v"):
        run(state=state.replace(v=state.v.at[1, 0].set(jnp.nan)))


def test_inf_in_positions_is_named():
    state = ok()[2]
    with pytest.raises(ValueError, match="State.x"):
        run(state=state.replace(x=state.x.at[0, 1].set(jnp.inf)))


def test_mismatched_shapes_are_named():
    state = ok()[2]
    with pytest.raises(ValueError, match="State.omega"):
        run(state=state.replace(omega=jnp.zeros(3)))
    scene = ok()[0]
    with pytest.raises(ValueError, match="Scene.mass"):
        run(scene=scene.replace(mass=jnp.ones(3)))


def test_nonpositive_time_step_is_rejected():
    with pytest.raises(ValueError, match="dt"):
        jg.Solver(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        jg.Solver(dt=-1e-5)


def test_zero_sweeps_are_rejected():
    with pytest.raises(ValueError, match="sweeps"):
        jg.Solver(sweeps=0)
    with pytest.raises(TypeError, match="sweeps"):
        jg.Solver(sweeps=2.5)


def test_a_non_boolean_accelerate_is_rejected():
    with pytest.raises(TypeError, match="accelerate"):
        jg.Solver(accelerate=1)


def test_an_unknown_colouring_is_rejected_by_name():
    with pytest.raises(ValueError, match="colouring.*'hash'"):
        jg.Solver(colouring="hash")


def test_end_time_before_the_state_time_is_rejected():
    state = ok()[2].replace(t=1.0)
    with pytest.raises(ValueError, match="t_end"):
        run(state=state, t_end=0.5)


def test_walls_with_left_not_below_right_are_rejected():
    scene = ok()[0].replace(walls=jg.Walls(left=1e-2, right=0.0))
    with pytest.raises(ValueError, match="left"):
        run(scene=scene)


def test_a_sphere_outside_the_walls_is_named():
    state = ok()[2]
    with pytest.raises(ValueError, match="particle 1 .* outside Walls.right"):
        run(state=state.replace(x=state.x.at[1, 0].set(2e-2)))


def test_wrong_argument_types_raise_type_errors():
    s, p, st, so = ok()
    with pytest.raises(TypeError, match="Params"):
        jg.simulate(s, {"eps": 0.9}, st, so, 1e-4)
    with pytest.raises(TypeError, match="Solver"):
        jg.simulate(s, p, st, 1e-5, 1e-4)


def test_unknown_record_name_is_rejected():
    s, p, st, so = ok()
    with pytest.raises(ValueError, match="record"):
        jg.simulate(s, p, st, so, 1e-4, record=("states", "pressure"))


def test_recording_interval_must_be_a_multiple_of_dt():
    s, p, st, so = ok()
    with pytest.raises(ValueError, match="every"):
        jg.simulate(s, p, st, so, 1e-4, every=1.5e-5)


def test_a_sphere_exactly_touching_a_wall_is_accepted():
    s, p, st, so = ok()
    fin, _ = jg.simulate(s, p, st.replace(x=st.x.at[0, 0].set(5e-4)), so, 1e-4)
    assert np.all(np.isfinite(np.asarray(fin.x)))

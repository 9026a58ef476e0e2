"""Every public entry point rejects each bad input with an error naming the field.

Entry points: ``step``, ``rollout``, ``simulate``, ``init_contacts`` and
``jaxgran.ed.simulate``.  The bad inputs are built past ``Params``' own check
(by pytree unflattening, which does not validate), so the entry points' checks
are the ones under test.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import ed

R, M = 5e-4, 1e-3


def good():
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, M),
                     walls=jg.Walls(left=0.0, right=1e-2, bottom=0.0, top=1e-2))
    state = jg.State(jnp.array([[2e-3, 1e-3], [5e-3, 1e-3]]), jnp.zeros((2, 2)), jnp.zeros(2))
    return scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state


def unchecked(params, **kw):
    """``params`` with fields replaced, bypassing the check at construction."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    names = ("eps", "mu", "beta0", "eps_wall", "mu_wall", "beta0_wall")
    return jax.tree_util.tree_unflatten(treedef, [kw.get(n, v) for n, v in zip(names, leaves)])


SOLVER = jg.Solver(dt=1e-5, sweeps=2)
ENTRY_POINTS = {
    "step": lambda s, p, st: jg.step(s, p, st, SOLVER),
    "rollout": lambda s, p, st: jg.rollout(s, p, st, SOLVER, 2),
    "simulate": lambda s, p, st: jg.simulate(s, p, st, SOLVER, 1e-4),
    "ed.simulate": lambda s, p, st: ed.simulate(s, p, st, 1e-3),
    "init_contacts": lambda s, p, st: jg.init_contacts(s, st, SOLVER),
}

W = jg.Walls(left=0.0, right=1e-2, bottom=0.0, top=1e-2)
BAD = {  # name: (change(scene, params, state), exception, message pattern, params involved)
    "negative radius": (lambda s, p, x: (s.replace(radius=jnp.array([R, -R])), p, x), ValueError, r"Scene\.radius", 0),
    "zero radius": (lambda s, p, x: (s.replace(radius=jnp.array([R, 0.0])), p, x), ValueError, r"Scene\.radius", 0),
    "zero mass": (lambda s, p, x: (s.replace(mass=jnp.array([M, 0.0])), p, x), ValueError, r"Scene\.mass", 0),
    "negative mass": (lambda s, p, x: (s.replace(mass=jnp.array([-M, M])), p, x), ValueError, r"Scene\.mass", 0),
    "NaN position": (lambda s, p, x: (s, p, x.replace(x=x.x.at[1, 0].set(jnp.nan))), ValueError, r"State\.x", 0),
    "Inf velocity": (lambda s, p, x: (s, p, x.replace(v=x.v.at[0, 1].set(jnp.inf))), ValueError, r"State\.v", 0),
    "NaN spin": (lambda s, p, x: (s, p, x.replace(omega=x.omega.at[0].set(jnp.nan))), ValueError, r"State\.omega", 0),
    "left >= right": (lambda s, p, x: (s.replace(walls=W.replace(left=1e-2, right=1e-2)), p, x), ValueError,
                      r"Walls\.left must be < Walls\.right", 0),
    "bottom >= top": (lambda s, p, x: (s.replace(walls=W.replace(bottom=2e-2)), p, x), ValueError,
                      r"Walls\.bottom must be < Walls\.top", 0),
    "eps > 1": (lambda s, p, x: (s, unchecked(p, eps=1.5), x), ValueError, r"Params\.eps must be in \[0, 1\]", 1),
    "eps < 0": (lambda s, p, x: (s, unchecked(p, eps_wall=-0.1), x), ValueError, r"Params\.eps_wall", 1),
    "mu < 0": (lambda s, p, x: (s, unchecked(p, mu=-0.1), x), ValueError, r"Params\.mu must be >= 0", 1),
    "beta0 > 1": (lambda s, p, x: (s, unchecked(p, beta0_wall=1.2), x), ValueError, r"Params\.beta0_wall", 1),
    "beta0 < -1": (lambda s, p, x: (s, unchecked(p, beta0=-1.5), x), ValueError, r"Params\.beta0 must", 1),
    "outside a wall": (lambda s, p, x: (s, p, x.replace(x=x.x.at[1, 0].set(2e-2))), ValueError,
                       r"particle 1 .* outside Walls\.right", 0),
    "too wide for the walls": (lambda s, p, x: (s.replace(radius=jnp.array([R, 6e-3])), p,
                                                x.replace(x=x.x.at[1].set(5e-3))), ValueError,
                               r"Scene\.radius: particle 1 .* cannot fit between Walls\.left", 0),
    "omega shape": (lambda s, p, x: (s, p, x.replace(omega=jnp.zeros(3))), ValueError,
                    r"State\.omega has shape \(3,\) but Scene\.radius has shape \(2,\)", 0),
    "x shape": (lambda s, p, x: (s, p, x.replace(x=jnp.zeros((3, 2)))), ValueError,
                r"State\.x has shape \(3, 2\) but Scene\.radius has shape \(2,\)", 0),
    "mass shape": (lambda s, p, x: (s.replace(mass=jnp.ones(3)), p, x), ValueError,
                   r"Scene\.mass has shape \(3,\) but Scene\.radius has shape \(2,\)", 0),
    "string positions": (lambda s, p, x: (s, p, x.replace(x="x")), TypeError, r"State\.x", 0),
    "boolean radius": (lambda s, p, x: (s.replace(radius=np.array([True, True])), p, x), TypeError,
                       r"Scene\.radius", 0),
    "ragged list": (lambda s, p, x: (s, p, x.replace(v=[[0.0, 0.0], [0.0]])), TypeError, r"State\.v", 0),
}


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
@pytest.mark.parametrize("bad", list(BAD))
def test_each_entry_point_names_the_bad_field(entry, bad):
    change, exc, pattern, uses_params = BAD[bad]
    if entry == "init_contacts" and uses_params:
        pytest.skip("init_contacts takes no Params")
    scene, params, state = change(*good())
    if entry == "rollout" and np.shape(state.x) == (2, 2) and isinstance(state.x, jax.Array):
        state = state.replace(contacts=jg.init_contacts(*good()[::2], SOLVER).contacts)
    with pytest.raises(exc, match=pattern):
        ENTRY_POINTS[entry](scene, params, state)


@pytest.mark.parametrize("field,value", [("eps", 1.5), ("eps_wall", -0.1), ("mu", -1.0), ("beta0", 1.2),
                                         ("beta0_wall", -2.0), ("eps", float("nan"))])
def test_params_out_of_range_raise_at_construction(field, value):
    with pytest.raises(ValueError, match=rf"Params\.{field}"):
        jg.Params(**{field: value})


def test_a_batch_of_params_is_checked_element_by_element():
    jg.Params(eps=jnp.array([0.5, 1.0]))
    with pytest.raises(ValueError, match=r"Params\.eps"):
        jg.Params(eps=jnp.array([0.5, 1.2]))


def test_params_rebuilt_by_jax_are_not_checked():
    # a gradient w.r.t. eps of 3 is no restitution coefficient, and vmap's in_axes hold ints and None
    grads = jax.grad(lambda p: 3.0 * p.eps)(jg.Params(eps=0.5))
    assert float(grads.eps) == 3.0
    axes = jg.Params(0, 0, None, 0, 0, None)
    out = jax.vmap(lambda p: p.eps * 1.0, in_axes=(axes,))(jg.Params(eps=jnp.array([0.2, 0.4]),
                                                                     mu=jnp.array([0.0, 0.1]), beta0=0.0))
    assert out.shape == (2,)


def test_lists_and_integers_are_converted_to_the_float_dtype():
    # the scene and run of test_validation's accepted case, so the compiled chunk is shared
    walls = jg.Walls(left=0.0, right=1e-2)
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, M), walls=walls)
    state = jg.State(jnp.array([[5e-4, 1e-3], [5e-3, 1e-3]]), jnp.zeros((2, 2)), jnp.zeros(2))
    params = jg.Params(eps=0.9, mu=0.5, beta0=0.2)
    ref, _ = jg.simulate(scene, params, state, SOLVER, 1e-4)
    ints = jg.State(x=np.asarray(state.x).tolist(), v=np.zeros((2, 2), int), omega=[0, 0], t=0)
    got, _ = jg.simulate(jg.Scene(radius=[R, R], mass=[M, M], walls=walls), params, ints, SOLVER, 1e-4)
    assert got.x.dtype == ref.x.dtype
    np.testing.assert_array_equal(np.asarray(got.x), np.asarray(ref.x))
    np.testing.assert_array_equal(np.asarray(got.v), np.asarray(ref.v))


@pytest.mark.slow   # twin: test_lists_and_integers_are_converted_to_the_float_dtype (float32, both engines' shared conversion)
def test_ed_converts_lists_and_integers_to_float64():
    scene, params, state = good()
    ints = jg.State(x=np.asarray(state.x, float).tolist(), v=np.zeros((2, 2), int), omega=[0, 0], t=0)
    ref, _ = ed.simulate(scene, params, state, 1e-3)
    got, _ = ed.simulate(jg.Scene(radius=[R, R], mass=[M, M], walls=scene.walls), params, ints, 1e-3)
    np.testing.assert_array_equal(got.x, ref.x)


def test_check_passes_good_input_and_names_bad_input():
    scene, params, state = good()
    assert jg.check(scene, params, state, SOLVER) is True
    with pytest.raises(ValueError, match=r"State\.v"):
        jg.check(scene, params, state.replace(v=state.v.at[0, 0].set(jnp.nan)))


def test_check_inside_jit_returns_the_value_checks_as_a_traced_boolean():
    scene, params, state = good()
    f = jax.jit(lambda x, eps: jg.check(scene, jg.Params(eps=eps), state.replace(x=x)))
    assert bool(f(state.x, 0.9))
    assert not bool(f(state.x.at[1, 0].set(2e-2), 0.9))   # outside the right wall
    assert not bool(f(state.x, 1.5))


def test_check_inside_jit_still_checks_shapes():
    scene, params, state = good()
    with pytest.raises(ValueError, match=r"State\.x has shape"):
        jax.jit(lambda x: jg.check(scene, params, state.replace(x=x)))(jnp.zeros((3, 2)))

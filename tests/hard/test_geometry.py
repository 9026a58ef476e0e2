"""Bad geometry: initial overlaps, exact wall contact, spheres outside the walls, coincident centres."""

import dataclasses

import pytest

import jaxgran as jg
from cases import CASES, CD, D, assert_case, pair_in_a_box, run


# the squeezed pile's removal of overlaps is over early (below 0.02 d by 0.4 ms): the slow job runs
# its first 5 ms and all 20 ms; the default job's twin is the coincident centres' separation
@pytest.fixture(params=[pytest.param(5e-3, id="5ms", marks=pytest.mark.slow),
                        pytest.param(None, id="20ms", marks=pytest.mark.slow)])
def squeezed(request):
    def case(name):
        c = CASES[name]
        return c if request.param is None else dataclasses.replace(c, t_end=request.param)
    return case


def test_ten_percent_overlaps_are_removed_with_a_small_kinetic_energy_gain(precision, squeezed):
    assert_case(run(squeezed("overlap_10pct")))


def test_ten_percent_overlaps_are_gone_at_the_end(precision, squeezed):
    assert_case(run(squeezed("overlap_10pct_gone")))


@pytest.mark.xfail(strict=True, reason="finding: in the first 7 steps (0.07 ms) the overlaps of the squeezed pile "
                   "grow from 0.10 d to 0.21 d before they shrink (below 0.02 d by 0.4 ms): 20 cold sweeps of the "
                   "split impulse cannot spread the whole block's dilation in one step")
def test_ten_percent_overlaps_never_grow_while_they_are_removed(precision, squeezed):
    assert_case(run(squeezed("overlap_10pct_no_growth")))


def test_sphere_exactly_touching_floor_and_wall_stays_put(precision):
    assert_case(run(CASES["touching_wall"]))


def test_coincident_centres_get_a_defined_normal_and_separate(precision):
    assert_case(run(CASES["coincident"]))


@pytest.mark.parametrize("where", [(-0.1 * D, 0.5 * D), (10.1 * D, 0.5 * D), (5 * D, -0.1 * D)])
def test_a_sphere_outside_the_walls_is_a_value_error_naming_the_wall(where):
    scene, params, state = pair_in_a_box([5 * D, 0.5 * D], list(where))()
    with pytest.raises(ValueError, match="outside Walls"):
        jg.simulate(scene, params, state, CD, 1e-4)

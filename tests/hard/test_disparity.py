"""Size and mass disparity."""

import pytest

from cases import CASES, assert_case, run


@pytest.mark.slow   # twin: test_a_1000_times_heavier_sphere_is_held_by_the_pile
def test_a_sphere_10_times_larger_lands_on_small_ones_and_is_held(precision):
    assert_case(run(CASES["radius_1_10"]))


def test_a_1000_times_heavier_sphere_is_held_by_the_pile(precision):
    assert_case(run(CASES["mass_1_1000"]))

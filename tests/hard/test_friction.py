"""Friction extremes on the small falling pile (200 spheres, no floor), float32 and float64."""

import pytest

from cases import CASES, assert_case, run


@pytest.mark.slow   # twin: test_jams' column with wall friction between Janssen and full weight
def test_wall_friction_of_10_brakes_the_pile_without_blowing_up(precision):
    assert_case(run(CASES["mu_wall_10"]))


def test_particle_friction_of_1_brakes_the_pile_without_blowing_up(precision):
    assert_case(run(CASES["mu_1"]))


def test_smooth_beta0_of_minus_1_leaves_spins_untouched(precision):
    assert_case(run(CASES["beta0_-1"]))


def test_beta0_of_0_spins_the_spheres_up(precision):
    assert_case(run(CASES["beta0_0"]))


def test_perfectly_rough_beta0_of_plus_1_spins_up_without_energy_gain(precision):
    assert_case(run(CASES["beta0_+1"]))


def test_frictionless_pile_falls_freely(precision):
    assert_case(run(CASES["mu_0"]))


def test_frictionless_pile_leaves_spins_untouched(precision):
    assert_case(run(CASES["mu_0_spins"]))

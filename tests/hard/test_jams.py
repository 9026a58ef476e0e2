"""Jams: touching lattices, an exact-fit row, a tall column."""

import pytest

from cases import CASES, assert_case, run


@pytest.mark.slow   # twin: test_column_with_wall_friction_puts_between_janssen_and_full_weight_on_the_floor
def test_touching_lattice_filling_the_box_stays_at_rest(precision):
    assert_case(run(CASES["lattice_delta_0"]))


def test_exact_fit_row_between_walls_falls_freely_and_stays_straight(precision):
    # rigid spheres exactly n d between walls carry no normal load, so Coulomb friction is zero
    assert_case(run(CASES["wedged_row"]))


@pytest.mark.slow   # twin: test_cd_contacts' static column, floor impulse = weight x interval
def test_column_on_frictionless_walls_puts_its_full_weight_on_the_floor(precision):
    # float32 needs the positions' low-order part (ContactCache.x_lo): without it the column ratchets
    # into 0.25 d of overlap and its floor carries 0.81 of the weight
    assert_case(run(CASES["column_mu_wall_0"]))


def test_column_with_wall_friction_puts_between_janssen_and_full_weight_on_the_floor(precision):
    assert_case(run(CASES["column_mu_wall_0.5"]))


@pytest.mark.slow
def test_a_1000_high_column_with_accelerated_sweeps_puts_its_full_weight_on_the_floor(precision):
    assert_case(run(CASES["column_1000"]))


@pytest.mark.slow
def test_tall_wide_column_settles_with_the_full_weight_on_the_floor(x64):
    assert_case(run(CASES["column_wide_slow"]))

"""Violent events: a 100 m/s projectile, a coarse and a fine time step."""

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _simulate
from cases import CASES, assert_case, run


@pytest.mark.slow   # twin: test_a_fast_sphere_in_a_small_pile_runs_with_sub_steps_and_stays_in_the_box
def test_projectile_at_100_m_s_with_dt_1e_6_stays_in_the_box(precision):
    assert_case(run(CASES["projectile_100_dt_1e-6"]))


@pytest.mark.slow
def test_projectile_at_100_m_s_with_dt_1e_5_is_handled_by_sub_steps():
    assert_case(run(CASES["projectile_100"]))


def test_coarse_dt_of_1e_3_falls_without_blowing_up(precision):
    assert_case(run(CASES["coarse_dt"]))


@pytest.mark.slow
def test_coarse_dt_of_1e_3_falls_for_0_1_s():
    assert_case(run(CASES["coarse_dt_long"]))


def test_fine_dt_of_1e_7_falls_without_overlap(precision):
    assert_case(run(CASES["fine_dt"]))


def test_sub_steps_keep_three_steps_of_the_fastest_particle_within_one_radius():
    # 100 m/s at dt = 1e-5 s flies 3 mm in three steps: six sub-steps bring it to 0.5 mm
    assert _simulate._substeps(np.array([[0.0, -100.0], [0.1, 0.0]]), np.full(2, 5e-4), 1e-5) == 6
    assert _simulate._substeps(np.array([[0.0, -1.0]]), np.full(1, 5e-4), 1e-5) == 1   # the falling pile


@pytest.mark.slow   # twin: test_contacts' particle outrunning the skin, sub-stepped by simulate
def test_a_fast_sphere_in_a_small_pile_runs_with_sub_steps_and_stays_in_the_box():
    from jaxgran.scenes import box_gas

    scene, params, state = box_gas(20, packing=0.3, v_rms=0.05, eps=0.9, mu=0.3)
    v = np.asarray(state.v, float).copy()
    v[0] = (60.0, 80.0)                                     # 100 m/s
    final, rec = jg.simulate(scene, params, state.replace(v=v), jg.Solver(dt=1e-5, sweeps=20), 1e-3)
    assert rec["info"]["max_substeps"] == 6 and rec["info"]["regrowths"] == 0
    x, r, w = np.asarray(final.x, float), float(scene.radius[0]), scene.walls
    assert np.all(np.isfinite(x))
    assert np.all((x - r >= w.left - 0.05 * r) & (x + r <= w.right + 0.05 * r))
    assert rec["info"]["max_overlap"] < 0.1 * 2 * r

"""The event-driven engine on the dense cases it can run, and inelastic collapse without TC."""

import time

import pytest

pytest.importorskip("numba")
import jaxgran.ed as ed  # noqa: E402

from cases import CASES, assert_case, resting, run  # noqa: E402


def test_ed_with_tc_runs_the_resting_pile_without_overlap():
    assert_case(run(CASES["ed_dense_pile"]))


def test_ed_with_tc_runs_the_falling_pile_without_overlap():
    assert_case(run(CASES["ed_falling_pile"]))


def test_ed_with_tc_settles_a_pile_dropped_onto_a_floor():
    assert_case(run(CASES["ed_pile_settles"]))


@pytest.mark.slow
def test_ed_with_tc_settles_the_dense_pile_on_its_floor():
    assert_case(run(CASES["ed_dense_pile_settles_slow"]))


def test_ed_without_tc_on_a_resting_pile_stops_with_an_inelastic_collapse_error():
    scene, params, state = resting()()
    t0 = time.perf_counter()
    with pytest.raises(ed.InelasticCollapseError):
        ed.simulate(scene, params, state, 0.5, tc=0.0)
    assert time.perf_counter() - t0 < 60

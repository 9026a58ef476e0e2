"""The CD engine's ``"contacts"`` record on a static column, and the analysis built on it.

The CD side of the record comes with the lead's step rewrite: until ``"contacts"`` is in
``jaxgran.RECORDABLE`` these tests are skipped (the consumers are tested on hand-built
records in test_analysis.py, and on ED runs in test_ed_contacts.py).
"""

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import analysis, observables, scenes

pytestmark = pytest.mark.skipif("contacts" not in jg.RECORDABLE,
                                reason='the CD engine does not record "contacts" yet')

N, EVERY = 5, 5e-3


@pytest.fixture(scope="module")
def column():
    # frictionless side walls: the floor carries the whole weight (scenes.zigzag_column)
    scene, params, state = scenes.zigzag_column(N)
    _, rec = jg.simulate(scene, params, state, jg.Solver(dt=1e-5, sweeps=20), 2 * EVERY,
                         record=("states", "wall_impulse", "contacts"), every=EVERY, progress=False)
    return scene, {k: np.asarray(v) if not isinstance(v, dict) else v for k, v in rec.items()}


def test_floor_normal_impulse_of_a_static_column_over_an_interval_is_its_weight_times_the_interval(column):
    scene, rec = column
    c = analysis.contacts_at(rec, 2)
    floor = c["contact_j"] == analysis.WALL_CODES["bottom"]
    weight = float(np.sum(np.asarray(scene.mass))) * 9.81
    # the floor pushes along its normal (0, 1): pn n_y summed is the vertical impulse
    np.testing.assert_allclose(np.sum(c["contact_pn"][floor] * c["contact_n"][floor, 1]), weight * EVERY,
                               rtol=0.02)


def test_contact_wall_force_matches_the_wall_impulse_record(column):
    _, rec = column
    np.testing.assert_allclose(analysis.wall_force_from_contacts(rec), observables.wall_force(rec),
                               rtol=1e-4, atol=1e-9)


def test_each_pair_appears_once_with_i_below_j(column):
    _, rec = column
    pairs = rec["contact_j"] >= 0
    assert np.all(rec["contact_i"][pairs] < rec["contact_j"][pairs])
    keys = set(zip(rec["contact_frame"].tolist(), rec["contact_i"].tolist(), rec["contact_j"].tolist()))
    assert len(keys) == len(rec["contact_i"])

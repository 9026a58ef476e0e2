"""The event-driven engine's ``"contacts"`` record against closed-form collisions."""

import numpy as np
import pytest

import jaxgran as jg
import jaxgran.ed as ed

D = 1e-3
R = D / 2
MASS = 2500.0 * np.pi * D**3 / 6
EPS = 0.8


def _run(x, v, walls=jg.Walls(), gravity=(0.0, 0.0), t_end=2e-3, every=1e-3, omega=None, mu=0.0):
    n = len(x)
    scene = jg.Scene(radius=np.full(n, R), mass=np.full(n, MASS), walls=walls, gravity=gravity, q=0.4)
    state = jg.State(x=np.asarray(x, float), v=np.asarray(v, float),
                     omega=np.zeros(n) if omega is None else np.asarray(omega, float), t=0.0)
    params = jg.Params(eps=EPS, mu=mu, beta0=0.0, eps_wall=EPS, mu_wall=mu, beta0_wall=0.0)
    return ed.simulate(scene, params, state, t_end, record=("states", "contacts"), every=every, tc=0.0)


def test_head_on_pair_impulse_is_reduced_mass_times_one_plus_eps_times_approach_speed():
    u = 0.1  # each ball moves at u towards the other: approach speed 2u
    _, rec = _run([[0.0, 0.0], [1.5 * D, 0.0]], [[u, 0.0], [-u, 0.0]], t_end=4e-3)
    assert rec["contact_i"].tolist() == [0] and rec["contact_j"].tolist() == [1]
    m12 = MASS / 2
    np.testing.assert_allclose(rec["contact_pn"], [m12 * (1 + EPS) * 2 * u], rtol=1e-12)
    np.testing.assert_allclose(rec["contact_pt"], [0.0], atol=1e-20)
    # the normal points from j (right) into i (left)
    np.testing.assert_allclose(rec["contact_n"], [[-1.0, 0.0]], atol=1e-12)


def test_pair_contact_is_in_the_frame_that_ends_its_interval():
    # the balls meet after 0.25 D / 0.1 m/s = 2.5 ms: in bin [2, 3) ms, frame 3
    _, rec = _run([[0.0, 0.0], [1.5 * D, 0.0]], [[0.1, 0.0], [-0.1, 0.0]], t_end=4e-3)
    assert rec["contact_frame"].tolist() == [3]
    assert rec["contact_frame"].dtype == np.int32
    assert rec["t"][3] == pytest.approx(3e-3)


def test_pair_impulse_changes_the_momentum_of_i_by_pn_n_plus_pt_t():
    # oblique frictional collision with spin: the momentum change of i over the bin is the stored impulse
    _, rec = _run([[0.0, 0.0], [1.2 * D, 0.6 * D]], [[0.1, 0.0], [-0.1, 0.02]], omega=[30.0, -10.0], mu=0.3,
                  t_end=4e-3)
    n, pn, pt = rec["contact_n"][0], rec["contact_pn"][0], rec["contact_pt"][0]
    impulse = pn * n + pt * np.array([-n[1], n[0]])
    k = rec["contact_frame"][0]
    np.testing.assert_allclose(MASS * (rec["v"][k, 0] - rec["v"][k - 1, 0]), impulse, rtol=1e-9)
    assert pt != 0.0


def test_wall_contact_has_the_wall_code_and_the_wall_normal():
    u = 0.2
    walls = jg.Walls(bottom=0.0)
    _, rec = _run([[0.0, R + 0.1 * D]], [[0.0, -u]], walls=walls)
    assert rec["contact_i"].tolist() == [0] and rec["contact_j"].tolist() == [-3]
    np.testing.assert_allclose(rec["contact_n"], [[0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(rec["contact_pn"], [MASS * (1 + EPS) * u], rtol=1e-12)


def test_collisions_of_one_wall_contact_in_one_interval_are_summed():
    # a ball bouncing between two walls 1.2 D apart at 2 m/s hits each at least twice in 1 ms
    u = 2.0
    walls = jg.Walls(left=-0.6 * D, right=0.6 * D)
    _, rec = _run([[0.0, 0.0]], [[u, 0.0]], walls=walls, t_end=1e-3, every=1e-3)
    n_hits = {}
    speed = u
    # closed form: each hit reverses and scales the speed by eps; impulse m (1 + eps) speed
    gap, t, side, total = 0.1 * D, 0.0, -2, {-1: 0.0, -2: 0.0}
    while True:
        t += gap / speed
        if t >= 1e-3:
            break
        total[side] += MASS * (1 + EPS) * speed
        n_hits[side] = n_hits.get(side, 0) + 1
        speed *= EPS
        side = -1 if side == -2 else -2
        gap = 0.2 * D
    got = dict(zip(rec["contact_j"].tolist(), rec["contact_pn"].tolist()))
    assert min(n_hits.values()) >= 2
    assert set(got) == {-1, -2}
    for side in (-1, -2):
        assert got[side] == pytest.approx(total[side], rel=1e-9)


def test_contacts_are_computed_only_when_asked():
    scene = jg.Scene(radius=np.full(2, R), mass=np.full(2, MASS), walls=jg.Walls(), gravity=(0.0, 0.0))
    state = jg.State(x=np.array([[0.0, 0.0], [1.5 * D, 0.0]]), v=np.array([[0.1, 0.0], [-0.1, 0.0]]),
                     omega=np.zeros(2), t=0.0)
    _, rec = ed.simulate(scene, jg.Params(), state, 4e-3, record=("states",), every=1e-3)
    assert not any(k.startswith("contact_") for k in rec)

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


def test_contact_impulses_account_for_every_particles_momentum_change_in_a_falling_pile():
    # momentum balance per particle and interval: m (v_k - v_{k-1}) = sum of its contact impulses + m g dt
    from jaxgran import scenes

    scene, params, state = scenes.falling_pile("b", n=40, bottom=False, relaxed=False)
    _, rec = ed.simulate(scene, params, state, 5e-3, record=("states", "contacts"), every=1e-3)
    assert len(rec["contact_i"]) > 20
    m = np.asarray(scene.mass, float)
    n = rec["contact_n"]
    p = rec["contact_pn"][:, None] * n + rec["contact_pt"][:, None] * np.stack([-n[:, 1], n[:, 0]], axis=1)
    for k in range(1, len(rec["t"])):
        got = np.zeros((40, 2))
        sel = rec["contact_frame"] == k
        np.add.at(got, rec["contact_i"][sel], p[sel])
        pair = sel & (rec["contact_j"] >= 0)
        np.add.at(got, rec["contact_j"][pair], -p[pair])
        dt = rec["t"][k] - rec["t"][k - 1]
        want = m[:, None] * (rec["v"][k] - rec["v"][k - 1] - np.asarray(scene.gravity) * dt)
        np.testing.assert_allclose(got, want, atol=1e-12 * float(np.abs(p).max()) + 1e-15)


def test_contacts_record_round_trips_through_a_run_file(tmp_path):
    from jaxgran import io

    _, rec = _run([[0.0, 0.0], [1.5 * D, 0.0]], [[0.1, 0.0], [-0.1, 0.0]], t_end=4e-3)
    _, back, _ = io.load_run(io.save_run(tmp_path / "run.npz", None, rec))
    for key in ("contact_frame", "contact_i", "contact_j", "contact_n", "contact_pn", "contact_pt"):
        np.testing.assert_array_equal(back[key], rec[key])
        assert back[key].dtype == rec[key].dtype


def test_a_resumed_run_records_the_contacts_of_the_uninterrupted_run_over_its_frames():
    # a dense box with a floor; binary-fraction times so that both runs share their output times
    every = 2.0**-10
    a = D * 1.01
    x = np.array([(R + 0.002 * D + (row % 2) * a / 2 + k * a, R + 0.002 * D + row * np.sqrt(3) / 2 * a)
                  for row in range(4) for k in range(8 - row % 2)])
    v = np.random.default_rng(7).normal(size=(len(x), 2)) * 0.1
    scene = jg.Scene(radius=np.full(len(x), R), mass=np.full(len(x), MASS),
                     walls=jg.Walls(left=0.0, right=7 * a + D + 0.004 * D, bottom=0.0))
    params, state = jg.Params(eps=0.9, mu=0.5, beta0=0.2), jg.State(x=x, v=v, omega=np.zeros(len(x)), t=0.0)
    rec_kw = dict(every=every, record=("contacts",))
    _, whole = ed.simulate(scene, params, state, 8 * every, **rec_kw)
    first, _ = ed.simulate(scene, params, state, 4 * every, **rec_kw)
    _, second = ed.simulate(scene, params, first, 8 * every, **rec_kw)
    late = whole["contact_frame"] > 4
    assert late.sum() > 20
    np.testing.assert_array_equal(second["contact_frame"] + 4, whole["contact_frame"][late])
    for key in ("contact_i", "contact_j", "contact_n", "contact_pn", "contact_pt"):
        np.testing.assert_array_equal(second[key], whole[key][late])

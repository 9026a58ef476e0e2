"""The CD engine's ``"contacts"`` record: a static column (weight, closed-form chain
forces, the ED engine), an isolated collision (``jaxgran.collision``), a dynamic scene
whose neighbour list is rebuilt inside the intervals (momentum balance), and what is
built on the record (wall force, ParaView export, force chains).

Every CD run here has the same shapes and static settings (N = 5 in the column's
channel, one ``SOLVER``, two intervals), so they share one compiled program.
"""

import math
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import analysis, ed, io, observables, plotting, scenes

N, EVERY = 5, 5e-3
G = 9.81
# fixed capacities: every scene below compiles to the same program
SOLVER = jg.Solver(dt=1e-5, sweeps=20, skin=2e-4, max_neighbors=8, max_per_cell=4, max_colors=4)
RECORD = ("states", "wall_impulse", "impulse", "contacts")


def _run(scene, params, state):
    _, rec = jg.simulate(scene, params, state, SOLVER, 2 * EVERY, record=RECORD, every=EVERY, progress=False)
    return rec


@pytest.fixture(scope="module")
def column():
    # frictionless side walls: the floor carries the whole weight (scenes.zigzag_column)
    scene, params, state = scenes.zigzag_column(N)
    return scene, _run(scene, params, state)


U, SPIN = 0.2, 300.0  # the colliding pair's speeds (m/s, towards each other) and the lower one's spin (rad/s)


@pytest.fixture(scope="module")
def collision_run():
    """Spheres 0-2 rest as a column; 3 (below, spinning) and 4 (above) meet head on
    in the middle of the channel, 0.5 mm apart at t = 0: impact at 1.25 ms."""
    scene, params, state = scenes.zigzag_column(N)
    x = np.asarray(state.x, float).copy()
    x[3], x[4] = (0.75e-3, 6e-3), (0.75e-3, 7.5e-3)
    v = np.zeros((N, 2))
    v[3], v[4] = (0.0, U), (0.0, -U)
    omega = np.zeros(N)
    omega[3] = SPIN
    state = jg.State(x=x, v=v, omega=omega, t=0.0)
    return scene, params, _run(scene, params, state)


@pytest.fixture(scope="module")
def rain():
    """Five spheres thrown about in the channel: pair and wall collisions, and a
    neighbour list rebuilt many times inside each interval."""
    scene, _, _ = scenes.zigzag_column(N)
    rng = np.random.default_rng(3)
    x = np.stack([np.where(np.arange(N) % 2, 1.0e-3, 0.5e-3) + rng.uniform(-1e-5, 1e-5, N),
                  1e-3 + 1.3e-3 * np.arange(N)], axis=1)
    v = rng.normal(size=(N, 2)) * 0.3
    state = jg.State(x=x, v=v, omega=rng.normal(size=N) * 100.0, t=0.0)
    params = jg.Params(eps=0.9, mu=0.3, beta0=0.2, mu_wall=0.2)
    return scene, _run(scene, params, state)


def _impulses(rec, sel):
    n = rec["contact_n"][sel].astype(float)
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    return rec["contact_pn"][sel, None] * n + rec["contact_pt"][sel, None] * t


def _momentum_balance(scene, rec):
    """(received, want) (K, N, 2): each particle's impulses from its contacts per interval,
    and m (v_k - v_{k-1} - g dt) from its states."""
    m = np.asarray(scene.mass, float)
    p = _impulses(rec, slice(None))
    k, i, j = (rec[key].astype(int) for key in ("contact_frame", "contact_i", "contact_j"))
    got = np.zeros((len(rec["t"]) - 1, N, 2))
    np.add.at(got, (k - 1, i), p)
    pair = j >= 0
    np.add.at(got, (k[pair] - 1, j[pair]), -p[pair])
    dt = np.diff(rec["t"])[:, None, None]
    want = m[None, :, None] * (np.diff(rec["v"].astype(float), axis=0) - np.asarray(scene.gravity) * dt)
    return got, want


def test_floor_normal_impulse_of_a_static_column_over_an_interval_is_its_weight_times_the_interval(column):
    scene, rec = column
    c = analysis.contacts_at(rec, 2)
    floor = c["contact_j"] == analysis.WALL_CODES["bottom"]
    weight = float(np.sum(np.asarray(scene.mass))) * G
    # the floor pushes along its normal (0, 1): pn n_y summed is the vertical impulse
    np.testing.assert_allclose(np.sum(c["contact_pn"][floor] * c["contact_n"][floor, 1]), weight * EVERY,
                               rtol=0.02)


def _chain_impulses(scene, dt):
    """Closed form of the static zigzag column (frictionless walls): pair (k, k+1) holds
    the weight of the N-1-k spheres above along the chain, at angle theta to the
    vertical (sin theta = width - 1 diameters = 0.5): (N-1-k) m g dt / cos theta;
    the floor the whole weight."""
    m = float(np.asarray(scene.mass)[0])
    cos = math.sqrt(1 - 0.5 ** 2)
    return np.array([(N - 1 - k) * m * G * dt / cos for k in range(N - 1)]), N * m * G * dt


def test_static_column_pair_impulses_are_the_chain_forces_of_the_closed_form(column):
    scene, rec = column
    c = analysis.contacts_at(rec, 2)
    pair = c["contact_j"] >= 0
    assert c["contact_i"][pair].tolist() == list(range(N - 1))
    assert c["contact_j"][pair].tolist() == list(range(1, N))
    chain, _ = _chain_impulses(scene, c["dt"])
    np.testing.assert_allclose(c["contact_pn"][pair], chain, rtol=0.02)


def test_cd_and_ed_give_the_static_column_the_same_contact_forces(column):
    # ED cannot start from touching spheres (inelastic collapse): the same column with
    # gaps of 1e-4 d settles within 2.5 ms and then carries its weight by rapid
    # collisions, which its contacts record holds (docs/outputs.md)
    scene, rec_cd = column
    scene_ed, params, state = scenes.zigzag_column(N, gap_d=1e-4)
    _, rec_ed = ed.simulate(scene_ed, params, state, EVERY, record=("contacts",), every=EVERY / 2)
    chain, floor = _chain_impulses(scene, 1.0)          # forces, N
    forces = {}
    for name, rec in (("cd", rec_cd), ("ed", rec_ed)):
        c = analysis.contacts_at(rec, 2)
        pair, bottom = c["contact_j"] >= 0, c["contact_j"] == analysis.WALL_CODES["bottom"]
        assert c["contact_j"][pair].tolist() == list(range(1, N))
        forces[name] = np.append(c["contact_pn"][pair], np.sum(c["contact_pn"][bottom])) / c["dt"]
        np.testing.assert_allclose(forces[name], np.append(chain, floor), rtol=0.01, err_msg=name)
    np.testing.assert_allclose(forces["cd"], forces["ed"], rtol=0.01)


@pytest.mark.parametrize("fixture", ["column", "collision_run", "rain"])
def test_contact_wall_force_matches_the_wall_impulse_record(fixture, request):
    rec = request.getfixturevalue(fixture)[-1]
    assert np.any(rec["contact_j"] < 0)
    np.testing.assert_allclose(analysis.wall_force_from_contacts(rec), observables.wall_force(rec),
                               rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("fixture", ["column", "collision_run", "rain"])
def test_each_pair_appears_once_with_i_below_j(fixture, request):
    rec = request.getfixturevalue(fixture)[-1]
    pairs = rec["contact_j"] >= 0
    assert np.all(rec["contact_i"][pairs] < rec["contact_j"][pairs])
    keys = set(zip(rec["contact_frame"].tolist(), rec["contact_i"].tolist(), rec["contact_j"].tolist()))
    assert len(keys) == len(rec["contact_i"])
    assert np.all(rec["contact_frame"] >= 1) and np.all(rec["contact_frame"] <= 2)
    np.testing.assert_allclose(np.linalg.norm(rec["contact_n"], axis=1), 1.0, rtol=1e-6)
    assert rec["contact_frame"].dtype == rec["contact_i"].dtype == rec["contact_j"].dtype == np.int32


def test_head_on_collision_impulse_is_the_law_and_survives_the_pairs_leaving_the_neighbour_list(collision_run):
    scene, params, rec = collision_run
    sel = rec["contact_j"] >= 3
    assert rec["contact_i"][sel].tolist() == [3] and rec["contact_j"][sel].tolist() == [4]
    assert rec["contact_frame"][sel].tolist() == [1]          # the impact at 1.25 ms, in [0, 5) ms
    r, m = float(scene.radius[3]), float(scene.mass[3])
    n = np.array([0.0, -1.0])                                 # from 4 (above) into 3
    v1, w1, _, _ = jg.collision(n, np.array([0.0, U]), SPIN, np.array([0.0, -U]), 0.0, r, r, m, m,
                                float(params.eps), float(params.mu), float(params.beta0), float(scene.q))
    p = m * (np.asarray(v1, float) - np.array([0.0, U]))
    want_pn, want_pt = p @ n, p @ np.array([-n[1], n[0]])
    assert abs(want_pt) > 0.05 * want_pn                      # the spin makes it a frictional impact
    np.testing.assert_allclose(rec["contact_n"][sel][0], n, atol=1e-6)
    np.testing.assert_allclose(rec["contact_pn"][sel][0], want_pn, rtol=1e-4)
    np.testing.assert_allclose(rec["contact_pt"][sel][0], want_pt, rtol=1e-3)
    # by t = 5 ms the pair is more than two skins apart: no list can still hold it (a list
    # is rebuilt before the pair distances move by one skin), so it left the list inside
    # the interval that holds its impulse
    gap = np.linalg.norm(rec["x"][1, 4] - rec["x"][1, 3]) - 2 * r
    assert gap > 2 * SOLVER.skin


def test_rebuilds_inside_intervals_neither_lose_nor_double_count_impulse(rain):
    scene, rec = rain
    # the list was rebuilt inside each interval: the relative displacement over it exceeds a
    # skin, which a list kept for the whole interval (moved by at most skin/2 at both ends) excludes
    for k in range(2):
        d = rec["x"][k + 1].astype(float) - rec["x"][k]
        assert np.sqrt(np.max(np.sum((d - d.mean(0)) ** 2, axis=1))) > SOLVER.skin
    pairs = rec["contact_j"] >= 0
    assert len(set(rec["contact_frame"][pairs].tolist())) == 2 and np.sum(pairs) >= 3
    got, want = _momentum_balance(scene, rec)
    scale = float(np.max(np.abs(want)))
    np.testing.assert_allclose(got, want, atol=1e-4 * scale)
    # the record's per-particle |P_n| totals agree with the "impulse" record
    tot = np.zeros((2, N))
    k, i, j = (rec[key].astype(int) for key in ("contact_frame", "contact_i", "contact_j"))
    np.add.at(tot, (k - 1, i), rec["contact_pn"])
    np.add.at(tot, (k[j >= 0] - 1, j[j >= 0]), rec["contact_pn"][j >= 0])
    assert np.all(tot <= rec["impulse"] * (1 + 1e-5) + 1e-12)   # |sum of P_n n| <= sum |P_n|


def test_vtk_export_of_a_cd_run_writes_its_contact_network(column, tmp_path):
    scene, rec = column
    paths = io.export_vtk(tmp_path / "col", scene, rec)
    assert str(tmp_path / "col_contacts.pvd") in paths
    files = [d.get("file") for d in ET.parse(tmp_path / "col_contacts.pvd").getroot().iter("DataSet")]
    assert len(files) == len(rec["t"])
    for k, name in enumerate(files):
        piece = ET.parse(tmp_path / name).getroot().find("PolyData/Piece")
        sel = rec["contact_frame"] == k
        assert piece.get("NumberOfLines") == str(int(sel.sum()))
        if k:
            data = {da.get("Name"): np.array(da.text.split(), float) for da in piece.find("CellData")}
            np.testing.assert_allclose(data["normal_impulse"], rec["contact_pn"][sel], rtol=1e-6)
            np.testing.assert_array_equal(data["j"], rec["contact_j"][sel])
    assert os.path.exists(tmp_path / files[-1])


def test_force_chains_draws_a_cd_run_with_widths_proportional_to_the_normal_impulse(column):
    scene, rec = column
    ax = plotting.force_chains(scene, rec, 2, max_width=4.0)
    c = analysis.contacts_at(rec, 2)
    widths = np.asarray(ax.collections[-1].get_linewidths())
    assert len(widths) == len(c["contact_pn"]) >= N
    np.testing.assert_allclose(widths, 4.0 * c["contact_pn"] / c["contact_pn"].max(), rtol=1e-6)
    import matplotlib.pyplot as plt
    plt.close(ax.figure)


def _step_slots(partner, pn):
    """One step's pair slots (C, N) for ``_record``'s table: normal +x, no tangential part."""
    partner = np.asarray(partner, np.int32)
    pn = np.asarray(pn, np.float32)
    i = np.arange(partner.shape[1])[None]
    n = np.broadcast_to(np.array([1.0, 0.0], np.float32), pn.shape + (2,))
    return {"partner": partner, "mask": (partner > i) & (pn > 0), "impulse": pn[..., None] * n,
            "normal": pn[..., None] * n, "wall_pn": np.zeros((0, 4), np.float32),
            "wall_pt": np.zeros((0, 4), np.float32)}


def test_the_contacts_table_sums_by_partner_whatever_the_slot_and_flags_a_full_row():
    import jax

    from jaxgran import _contacts, _record

    accumulate = jax.jit(_record.accumulate)     # one small program for the three steps
    scene = jg.Scene(radius=np.full(4, 5e-4), mass=np.full(4, 1e-6), walls=jg.Walls())
    cache = type("Cache", (), {"max_neighbors": 2})()
    acc = _record.empty_bins(("contacts",), scene, np.float32, cache)["contacts"]
    # step 1: pair (0, 1) in colour 0; step 2 (after a rebuild): the same pair in colour 1,
    # and (0, 2) new in colour 0; pairs seen from the higher index (1, 0) do not count
    acc = accumulate({"contacts": acc}, {"contacts": _step_slots([[1, 0, 4, 4], [4, 4, 4, 4]],
                                                                           [[1.0, 1.0, 0, 0], [0, 0, 0, 0]])})
    acc = accumulate(acc, {"contacts": _step_slots([[2, 4, 0, 4], [1, 0, 4, 4]],
                                                           [[3.0, 0, 3.0, 0], [2.0, 2.0, 0, 0]])})
    t = acc["contacts"]
    assert np.asarray(t["partner"])[0].tolist() == [1, 2] and np.all(np.asarray(t["partner"])[1:] == 4)
    np.testing.assert_array_equal(np.asarray(t["impulse"])[0, :, 0], [3.0, 3.0])
    assert int(t["overflow"]) == 0
    rows = _record.contact_rows(_one_interval(t), 0, ())
    assert rows["contact_i"].tolist() == [0, 0] and rows["contact_j"].tolist() == [1, 2]
    np.testing.assert_allclose(rows["contact_pn"], [3.0, 3.0])
    # a third partner of particle 0 in the interval: no room in a row of 2, the overflow bit
    # that makes simulate regrow max_neighbors and redo the chunk
    full = accumulate(acc, {"contacts": _step_slots([[3, 4, 4, 4], [4, 4, 4, 4]],
                                                            [[1.0, 0, 0, 0], [0, 0, 0, 0]])})["contacts"]
    assert int(full["overflow"]) == _contacts.OVERFLOW_NEIGHBORS


def _one_interval(table):
    """One interval's table with a leading K = 1 axis, as rollout returns it."""
    return {k: np.asarray(v)[None] for k, v in table.items()}

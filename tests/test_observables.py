"""jaxgran.observables on hand-built records, against hand computations and conservation laws."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
import jaxgran.ed
from jaxgran import observables as ob
from jaxgran.neighbours import close_pairs
from jaxgran.scenes import bouncing_ball, hex_lattice

G = 9.81


def _scene(n, r=5e-4, mass=None, walls=None):
    mass = np.full(n, 1e-6) if mass is None else np.asarray(mass, float)
    walls = jg.Walls(left=0.0, right=5e-3) if walls is None else walls
    return jg.Scene(radius=jnp.asarray(np.full(n, r)), mass=jnp.asarray(mass), walls=walls,
                    gravity=(0.0, -G), q=0.4)


@pytest.fixture
def rec3():
    """3 particles, 2 bins of 1 ms: t = 0, 1, 2 ms."""
    t = np.array([0.0, 1e-3, 2e-3])
    x = np.array([
        [[1e-3, 1.0e-3], [2e-3, 2.0e-3], [3e-3, 4.6e-3]],
        [[1e-3, 1.2e-3], [2e-3, 3.1e-3], [3e-3, 4.6e-3]],
        [[1e-3, 1.4e-3], [2e-3, 3.2e-3], [3e-3, 4.6e-3]],
    ])
    v = np.array([
        [[0.1, 0.0], [0.0, -0.2], [0.3, 0.4]],
        [[0.1, -G * 1e-3], [0.5, 0.0], [0.3, 0.4]],
        [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
    ])
    return {"t": t, "t_bins": t.copy(), "x": x, "v": v,
            "omega": np.array([[2.0, -3.0, 1e-5]] * 3),
            "impacts": np.array([[2, 0, 5], [1, 1, 0]], np.int32),
            "impulse": np.array([[1.0, 2.0, 4.0], [8.0, 16.0, 32.0]]) * 1e-9,
            "wall_impulse": np.arange(16, dtype=float).reshape(2, 4, 2) * 1e-9}


def test_collision_rate_is_counts_per_particle_per_millisecond_of_each_bin():
    tb = np.array([0.0, 1e-3, 3e-3])                          # bins of 1 and 2 ms
    rec = {"t_bins": tb, "impacts": np.array([[2, 0, 5], [1, 1, 0]], np.int32)}
    np.testing.assert_allclose(ob.collision_rate(rec), [[2, 0, 5], [0.5, 0.5, 0]])


def test_recent_collision_rate_sums_the_bins_of_the_last_window():
    tb = 0.5e-3 * np.arange(4)                                 # bins of 0.5 ms
    rec = {"t_bins": tb, "impacts": np.array([[1, 0], [2, 0], [3, 4]], np.int32)}
    np.testing.assert_allclose(ob.recent_collision_rate(rec, 1.5e-3, window=1e-3), [5, 4])   # (2 + 3) / 1 ms
    np.testing.assert_allclose(ob.recent_collision_rate(rec, 0.5e-3, window=1e-3), [2, 0])   # cut at t0
    np.testing.assert_allclose(ob.recent_collision_rate(rec, 0.0), [0, 0])


def test_momentum_transfer_rate_is_impulse_per_time_over_each_particles_weight():
    tb = np.array([0.0, 1e-3, 3e-3])
    m = np.array([1e-6, 2e-6])
    rec = {"t_bins": tb, "impulse": np.array([[m[0] * G * 1e-3, 0.0], [0.0, 3 * m[1] * G * 2e-3]])}
    np.testing.assert_allclose(ob.momentum_transfer_rate(rec, _scene(2, mass=m)), [[1, 0], [0, 3]])


def test_momentum_transfer_rate_of_a_bouncing_ball_balances_its_weight_and_momentum_change():
    # floor impulse over [0, T] = m g T + m (v(T) - v(0)): the rate is 1 + dv_y / (g T)
    scene, params, state = bouncing_ball(1e-3, 0.9)
    _, rec = jg.ed.simulate(scene, params, state, 0.1, record=("states", "impulse"), every=0.1)
    expected = 1 + (rec["v"][1, 0, 1] - rec["v"][0, 0, 1]) / (G * 0.1)
    np.testing.assert_allclose(ob.momentum_transfer_rate(rec, scene)[0, 0], expected, rtol=1e-9)


def test_kinetic_profile_averages_speed_squared_per_layer_and_leaves_empty_layers_nan(rec3):
    z, kin, count = ob.kinetic_profile(rec3, 0.0, dz=2e-3)
    np.testing.assert_allclose(z, [1e-3, 3e-3, 5e-3])                   # from the lowest centre
    np.testing.assert_array_equal(count, [2, 1])                        # 1.0, 2.0 | 4.6 mm
    np.testing.assert_allclose(kin, [(0.1 ** 2 + 0.2 ** 2) / 2, 0.3 ** 2 + 0.4 ** 2])
    z, kin, count = ob.kinetic_profile(rec3, 0.0, dz=1e-3, z0=0.0)
    np.testing.assert_array_equal(count, [0, 1, 1, 0, 1])
    assert np.isnan(kin[0]) and np.isnan(kin[3])
    np.testing.assert_allclose(kin[[1, 2, 4]], [0.01, 0.04, 0.25])


def test_pressure_profile_assigns_each_bins_impulse_to_the_layer_at_the_bins_start(rec3):
    # layers of 1 mm from z0 = 1 mm: particle 1 is in layer 1 at t = 0 (2.0 mm) and layer 2 at 1 ms (3.1 mm)
    z, pp = ob.pressure_profile(rec3, 0.0, window=2e-3, dz=1e-3, z0=1e-3)
    np.testing.assert_allclose(z, 1e-3 + 1e-3 * np.arange(5))
    np.testing.assert_allclose(pp, np.array([1 + 8, 2, 16, 4 + 32]) * 1e-9)
    z, pp = ob.pressure_profile(rec3, 1e-3, window=1e-3, dz=1e-3, z0=1e-3)
    np.testing.assert_allclose(pp, np.array([8, 0, 16, 32]) * 1e-9)


def test_pressure_profile_layers_default_to_two_lattice_rows_of_the_diameter(rec3):
    z, _ = ob.pressure_profile(rec3, 0.0, window=1e-3, d=1e-3)
    np.testing.assert_allclose(np.diff(z), math.sqrt(3) * 1e-3)
    z, _ = ob.pressure_profile(rec3, 0.0, window=1e-3, scene=_scene(3, r=1e-3))
    np.testing.assert_allclose(np.diff(z), math.sqrt(3) * 2e-3)


def test_pressure_profile_rejects_a_window_that_is_not_whole_bins(rec3):
    with pytest.raises(ValueError, match="t \\+ window"):
        ob.pressure_profile(rec3, 0.0, window=1.5e-3)


def test_spin_map_gives_the_sense_of_rotation_with_a_dead_band(rec3):
    np.testing.assert_array_equal(ob.spin_map(rec3, 1e-3), [1, -1, 0])     # 1e-5 rad/s < SPIN_TOL
    np.testing.assert_array_equal(ob.spin_map(rec3, 1e-3, tol=0.0), [1, -1, 1])
    assert ob.spin_map(rec3).shape == (3, 3)


def test_velocity_change_removes_free_fall(rec3):
    dv = ob.velocity_change(rec3, _scene(3), 0.0, delta=1e-3)
    np.testing.assert_allclose(dv[0], [0.0, 0.0], atol=1e-15)    # fell freely for 1 ms: no collision
    np.testing.assert_allclose(dv[1], [0.5, 0.2 + G * 1e-3])      # the paper's dv_z = dv_z + g dt
    np.testing.assert_allclose(dv[2], [0.0, G * 1e-3])            # kept its velocity: something held it up


def test_velocity_change_needs_both_times_on_the_output_grid(rec3):
    with pytest.raises(ValueError, match="t \\+ delta"):
        ob.velocity_change(rec3, _scene(3), 1e-3, delta=5e-3)


def test_paper_omega_r_equals_v_z_for_a_sphere_rolling_down_the_right_wall_without_slip():
    r = 5e-4
    omega = 1.0 / r          # chosen so that the contact point with the right wall is at rest, v_z = -1 m/s
    v = np.array([0.0, -1.0])
    # rigid-body kinematics: the contact point x + r e_x moves at v + omega e_z x (r e_x)
    contact = v + np.cross([0.0, 0.0, omega], [r, 0.0, 0.0])[:2]
    np.testing.assert_allclose(contact, 0.0, atol=1e-12)
    rec = {"t": np.array([0.0]), "x": np.array([[[5e-3 - r, 1e-2]]]), "v": v[None, None],
           "omega": np.array([[omega]])}
    tr = ob.track(rec, _scene(1, r=r), [0])
    np.testing.assert_allclose(tr["omega_r"], tr["v_z"])
    assert tr["omega_r"][0, 0] < 0 and tr["omega"][0, 0] > 0      # "negative omega r: counter-clockwise"


def test_track_returns_the_chosen_particles_time_series(rec3):
    tr = ob.track(rec3, _scene(3), np.array([2, 0]))
    assert tr["v_z"].shape == tr["omega"].shape == tr["z"].shape == (3, 2)
    np.testing.assert_allclose(tr["v_z"][:, 1], [0.0, -G * 1e-3, 0.0])
    np.testing.assert_allclose(tr["z"][:, 0], 4.6e-3)


def test_centre_of_mass_is_mass_weighted():
    m = np.array([1.0, 3.0]) * 1e-6
    rec = {"t": np.array([0.0]), "x": np.array([[[0.0, 1.0], [0.0, 5.0]]]),
           "v": np.array([[[0.0, 4.0], [0.0, 0.0]]])}
    com = ob.centre_of_mass(rec, _scene(2, mass=m))
    np.testing.assert_allclose(com["z"], [4.0])
    np.testing.assert_allclose(com["v_z"], [1.0])


def test_wall_force_is_impulse_over_bin_width():
    rec = {"t_bins": np.array([0.0, 1e-3, 3e-3]), "wall_impulse": np.ones((2, 4, 2)) * 1e-6}
    f = ob.wall_force(rec)
    np.testing.assert_allclose(f[0], 1e-3)
    np.testing.assert_allclose(f[1], 0.5e-3)


@pytest.mark.parametrize("func, key, entry", [
    (lambda r: ob.collision_rate(r), "impacts", "impacts"),
    (lambda r: ob.wall_force(r), "wall_impulse", "wall_impulse"),
    (lambda r: ob.kinetic_profile(r, 0.0), "x", "states"),
    (lambda r: ob.pressure_profile(r, 0.0, 1e-3), "impulse", "impulse"),
])
def test_a_missing_record_names_the_record_entry_to_pass(rec3, func, key, entry):
    rec = {k: v for k, v in rec3.items() if k != key}
    with pytest.raises(ValueError, match=f'record=\\(\\.\\.\\., "{entry}"\\)'):
        func(rec)


def test_a_time_off_the_output_grid_names_the_nearest_output_times(rec3):
    with pytest.raises(ValueError, match="0.0015 s is not an output time.*0.001, 0.002"):
        ob.kinetic_profile(rec3, 0.0015)
    assert ob.frame_index(rec3, 1e-3 * (1 + 1e-7)) == 1          # round-off is accepted


# --------------------------------------------------------------------------- cracks

D = 1e-3
WIDTH = 20.2 * D


def _crack_scene(n):
    return _scene(n, r=D / 2, walls=jg.Walls(left=0.0, right=WIDTH))


def _records_at(x):
    return {"t": np.array([0.0, 1e-3]), "x": np.stack([x, x])}


def _block(rows, y0=0.0):
    return hex_lattice(39 * (rows // 2) + 20 * (rows % 2), WIDTH, d=D, y0=y0)


def test_two_blocks_with_a_gap_give_one_crack_at_the_gap():
    low = _block(5)                                  # top row of 20, under the upper block's first row of 20
    top_low = low[:, 1].max() + D / 2
    high = _block(6, y0=top_low + 0.3 * D)           # its bottom surface 0.3 d above the lower block's top
    x = np.concatenate([low, high])
    found = ob.cracks(_records_at(x), _crack_scene(len(x)), t=0.0)
    assert len(found) == 1
    c = found[0]
    np.testing.assert_allclose([c.z_low_top, c.z_high_bottom], [top_low, top_low + 0.3 * D])
    np.testing.assert_allclose(c.z, top_low + 0.15 * D)
    np.testing.assert_allclose(c.opening, 0.3 * D, rtol=1e-6)   # straight above each other; float32 radii
    assert (c.n_below, c.n_above) == (len(low), len(high))


def test_a_single_block_has_no_crack():
    x = _block(8)
    assert ob.cracks(_records_at(x), _crack_scene(len(x))) == []
    assert ob.first_crack(_records_at(x), _crack_scene(len(x))) is None


def test_loose_particles_above_a_block_are_not_a_crack():
    block = _block(6)
    top = block[:, 1].max()
    loose = np.array([[2e-3, top + 3 * D], [8e-3, top + 5 * D], [9.2e-3, top + 5 * D], [15e-3, top + 9 * D]])
    x = np.concatenate([block, loose])
    assert ob.cracks(_records_at(x), _crack_scene(len(x))) == []


def test_first_crack_is_the_earliest_one():
    low = _block(5)
    top_low = low[:, 1].max() + D / 2
    joined = np.concatenate([low, _block(4, y0=top_low)])            # touching: one piece
    split = np.concatenate([low, _block(4, y0=top_low + 0.5 * D)])
    rec = {"t": np.array([0.0, 1e-3, 2e-3]), "x": np.stack([joined, split, split])}
    c = ob.first_crack(rec, _crack_scene(len(joined)))
    assert c is not None and c.t == 1e-3
    np.testing.assert_allclose(c.opening, 0.5 * D, rtol=1e-6)


def test_neighbour_search_finds_the_same_links_as_all_pairs():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 10 * D, (300, 2))
    r = np.full(300, D / 2)
    i, j = close_pairs(x, r, 0.1 * D)
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1) - D
    ii, jj = np.nonzero(np.triu(dist < 0.1 * D, k=1))
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(ii.tolist(), jj.tolist()))


def _wall_track(v_z, omega, x_gap, r=5e-4, right=5e-3):
    """One particle next to the right wall at x = right - r - x_gap, over len(v_z) frames."""
    k = len(v_z)
    x = np.zeros((k, 1, 2))
    x[:, 0, 0] = right - r - np.asarray(x_gap, float)
    v = np.zeros((k, 1, 2))
    v[:, 0, 1] = v_z
    return {"t": 1e-3 * np.arange(k), "x": x, "v": v, "omega": np.asarray(omega, float)[:, None]}


def test_wall_slip_is_zero_for_a_sphere_rolling_down_the_right_wall():
    r = 5e-4
    rec = _wall_track([-0.3, -0.5], [0.3 / r, 0.5 / r], [0.0, 0.0])   # v_z = -omega r: the contact point rests
    ws = ob.wall_slip(rec, _scene(1), 0)
    np.testing.assert_allclose(ws["slip"], 0.0, atol=1e-7)     # the scene's radius is float32
    assert ws["touching"].all()


def test_wall_slip_of_a_sliding_sphere_is_its_velocity_and_far_spheres_do_not_touch():
    ws = ob.wall_slip(_wall_track([-0.4], [0.0], [0.2e-3]), _scene(1), 0)   # 0.2 d from the wall
    np.testing.assert_allclose(ws["slip"], [-0.4])
    assert not ws["touching"].any()


def test_stick_episodes_are_runs_of_frames_touching_with_adapted_velocities():
    r = 5e-4
    v_z = np.full(8, -0.5)
    omega = np.array([0, 0, 0.5, 0.5, 0.5, 0, 0.5, 0]) / r      # sticks in frames 2-4, alone in 6
    eps = ob.stick_episodes(_wall_track(v_z, omega, np.zeros(8)), _scene(1), 0)
    assert eps == [(pytest.approx(2e-3), pytest.approx(4e-3))]   # frame 6 alone is shorter than min_frames


def test_stick_episodes_reject_a_missing_wall():
    with pytest.raises(ValueError, match="left wall"):
        ob.stick_episodes(_wall_track([0.0], [0.0], [0.0]), _scene(1, walls=jg.Walls(right=5e-3)), 0, wall="left")


def _chain_records(spins, rate=None):
    """A touching chain of len(spins) spheres of d = 1 mm along x, with the given spins."""
    n = len(spins)
    x = np.stack([np.stack([1e-3 * (0.5 + np.arange(n)), np.full(n, 1e-3)], axis=1)] * 2)
    rec = {"t": np.array([0.0, 1e-3]), "t_bins": np.array([0.0, 1e-3]), "x": x, "v": np.zeros_like(x),
           "omega": np.stack([np.asarray(spins, float)] * 2)}
    if rate is not None:
        rec["impacts"] = np.asarray(rate, np.int32)[None]     # collisions in the one 1 ms bin
    return rec


def test_spin_alternation_is_one_for_meshing_gears_and_zero_for_equal_spins():
    scene = _scene(4, walls=jg.Walls(left=0.0, right=10e-3))
    assert ob.spin_alternation(_chain_records([1, -1, 1, -1]), scene, 0.0) == (1.0, 3)
    assert ob.spin_alternation(_chain_records([2, 3, 1, 5]), scene, 0.0) == (0.0, 3)
    assert ob.spin_alternation(_chain_records([1, -1, 0, -1]), scene, 0.0) == (1.0, 1)   # non-spinning drop out


def test_spin_alternation_with_min_rate_keeps_pairs_of_frequently_colliding_particles():
    scene = _scene(4, walls=jg.Walls(left=0.0, right=10e-3))
    rec = _chain_records([1, -1, -1, 1], rate=[6, 6, 1, 6])
    assert ob.spin_alternation(rec, scene, 1e-3, min_rate=5.0) == (1.0, 1)      # only the pair (0, 1)
    frac, n = ob.spin_alternation(rec, scene, 1e-3, min_rate=50.0)
    assert math.isnan(frac) and n == 0

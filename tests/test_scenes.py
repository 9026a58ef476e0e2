"""jaxgran.scenes: the paper's lattice, numbering, box, velocities and parameters.

References are the paper's text (Luding et al. 1996, section 2 and Fig. 1) and
plain geometry, not the builder's own formulas.
"""

import math

import jax
import numpy as np
import pytest

from jaxgran import scenes
from jaxgran.scenes import falling_pile, hex_lattice, paper_index, paper_number

D = 1e-3
A = D * 1.01          # lattice constant d (1 + Delta), Delta = 0.01
WIDTH = 20.2 * D      # L = 20.2 d


@pytest.fixture(scope="module")
def lattice():
    return hex_lattice(1562, WIDTH)


def _row_of(x, i):
    return np.flatnonzero(np.isclose(x[:, 1], x[i, 1], rtol=0, atol=1e-9))


def test_particle_371_is_the_rightmost_of_its_row_next_to_the_right_wall(lattice):
    i = paper_index(371)
    row = _row_of(lattice, i)
    assert lattice[i, 0] == lattice[row, 0].max()
    gap = WIDTH - (lattice[i, 0] + D / 2)
    assert 0 <= gap < 0.05 * D          # touching the wall up to the lattice's slack (0.01 d)
    assert len(row) == 20               # a long row: the sphere is at the wall, not half a spacing off


def test_particles_390_409_428_follow_the_upper_left_diagonal_of_371(lattice):
    chain = [paper_index(k) for k in (371, 390, 409, 428)]
    assert np.diff(chain).tolist() == [19, 19, 19]
    # each is the lattice neighbour at 120 degrees from the +x axis (up and to the left)
    step = A * np.array([math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)])
    np.testing.assert_allclose(np.diff(lattice[chain], axis=0), np.tile(step, (3, 1)), rtol=0, atol=1e-12)
    # geometrically adjacent: each is at the nearest-neighbour distance of the previous one
    for i, j in zip(chain, chain[1:]):
        dist = np.linalg.norm(np.delete(lattice, i, axis=0) - lattice[i], axis=1)
        assert np.linalg.norm(lattice[j] - lattice[i]) == pytest.approx(dist.min(), rel=1e-12)


def test_particles_369_370_are_the_left_neighbours_of_371_in_its_row(lattice):
    i369, i370, i371 = (paper_index(k) for k in (369, 370, 371))
    np.testing.assert_allclose(lattice[i371] - lattice[i370], [A, 0], atol=1e-12)
    np.testing.assert_allclose(lattice[i370] - lattice[i369], [A, 0], atol=1e-12)


def test_rows_alternate_20_and_19_spheres_bottom_to_top(lattice):
    ys, counts = np.unique(np.round(lattice[:, 1], 12), return_counts=True)
    assert len(ys) == 81                              # 40 pairs of rows (1560) + 2 spheres
    assert counts[:-1].tolist() == [20, 19] * 40
    assert counts[-1] == 2
    np.testing.assert_allclose(np.diff(ys), math.sqrt(3) / 2 * A, rtol=1e-9)
    # numbering: bottom to top, left to right
    order = np.lexsort((lattice[:, 0], np.round(lattice[:, 1], 12)))
    assert order.tolist() == list(range(1562))


def test_nearest_neighbour_distance_is_the_lattice_constant(lattice):
    d = np.linalg.norm(lattice[:, None] - lattice[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), A, rtol=1e-12)
    # an interior sphere has the triangular lattice's six neighbours
    assert np.sum(np.isclose(d[paper_index(400)], A, rtol=1e-9)) == 6


def test_box_is_20_2_diameters_wide_with_the_spheres_inside():
    scene, _, state = falling_pile("a", bottom=True, relaxed=False)
    x, r = np.asarray(state.x, float), np.asarray(scene.radius, float)
    assert scene.walls.left == 0.0
    assert scene.walls.right == pytest.approx(20.2e-3, rel=1e-12)
    assert scene.walls.bottom == 0.0 and scene.walls.top is None
    assert np.all(x[:, 0] - r >= scene.walls.left - 1e-9)
    assert np.all(x[:, 0] + r <= scene.walls.right + 1e-9)
    assert np.all(x[:, 1] - r >= scene.walls.bottom - 1e-9)


def test_the_default_scene_is_the_papers_at_t0_without_the_floor():
    scene, _, _ = falling_pile("b", relaxed=False)
    assert scene.walls.present() == ("left", "right")


def test_spheres_are_glass_of_diameter_1_mm():
    scene, _, state = falling_pile("a", n=50, relaxed=False)
    np.testing.assert_allclose(np.asarray(scene.radius), 0.5e-3, rtol=1e-6)
    # 2500 kg/m^3 * (4/3) pi (0.5 mm)^3 = 1.308997e-6 kg
    np.testing.assert_allclose(np.asarray(scene.mass), 1.308997e-6, rtol=1e-6)
    assert scene.q == 0.4
    assert scene.gravity == (0.0, -9.81)
    assert state.x.shape == (50, 2) and state.omega.shape == (50,)


def test_rms_velocity_is_exactly_v_rms_with_zero_mean():
    _, _, state = falling_pile("b", seed=3, v_rms=0.05, relaxed=False)
    v = np.asarray(state.v, float)
    assert math.sqrt(np.mean(np.sum(v * v, axis=1))) == pytest.approx(0.05, rel=1e-6)
    np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=1e-8)
    np.testing.assert_array_equal(np.asarray(state.omega), 0.0)


def test_velocities_are_reproducible_per_seed():
    v0 = np.asarray(falling_pile("a", n=100, seed=0, relaxed=False)[2].v)
    np.testing.assert_array_equal(v0, np.asarray(falling_pile("a", n=100, seed=0, relaxed=False)[2].v))
    assert not np.allclose(v0, np.asarray(falling_pile("a", n=100, seed=1, relaxed=False)[2].v))


def test_preset_a_is_the_papers_figure_1a():
    _, p, _ = falling_pile("a", n=10, relaxed=False)
    assert (p.eps, p.eps_wall, p.mu, p.mu_wall, p.beta0, p.beta0_wall) == (0.96, 0.92, 0.5, 1.0, 0.2, 0.2)


def test_preset_b_is_the_papers_figure_1b():
    _, p, _ = falling_pile("b", n=10, relaxed=False)
    assert (p.eps, p.eps_wall, p.mu, p.mu_wall, p.beta0, p.beta0_wall) == (0.9, 0.9, 0.5, 0.5, 0.2, 0.2)


def test_keyword_overrides_a_params_field():
    _, p, _ = falling_pile("b", n=10, mu_wall=0.8, eps=0.7, relaxed=False)
    assert (p.mu_wall, p.eps, p.mu, p.eps_wall) == (0.8, 0.7, 0.5, 0.9)


def test_bad_preset_raises_value_error():
    with pytest.raises(ValueError, match="preset"):
        falling_pile("c", relaxed=False)


def test_unknown_keyword_raises_type_error_naming_it():
    with pytest.raises(TypeError, match="friction_wall"):
        falling_pile("a", friction_wall=0.3, relaxed=False)


def test_paper_index_and_number_are_inverse_with_range_checks():
    assert paper_index(1) == 0 and paper_index(1562) == 1561
    assert paper_number(paper_index(371)) == 371
    for bad in (0, 1563):
        with pytest.raises(ValueError):
            paper_index(bad)
    with pytest.raises(ValueError):
        paper_number(1562)


def test_lattice_too_wide_for_the_box_raises():
    with pytest.raises(ValueError, match="width"):
        hex_lattice(40, 20.0 * D)      # a row of 20 needs 20.19 d


def test_arrays_follow_the_jax_default_precision():
    scene, _, state = falling_pile("a", n=10, relaxed=False)
    assert state.x.dtype == np.float32 and scene.mass.dtype == np.float32
    with jax.enable_x64(True):
        scene, _, state = falling_pile("a", n=10, relaxed=False)
        assert state.x.dtype == np.float64 and state.v.dtype == np.float64


def test_bouncing_ball_starts_at_height_h0_above_the_floor():
    scene, params, state = scenes.bouncing_ball(0.01, 0.8, r=0.5e-3)
    assert scene.walls.present() == ("bottom",)
    assert float(state.x[0, 1]) - 0.5e-3 == pytest.approx(0.01, rel=1e-6)
    assert params.eps == 0.8 and params.eps_wall == 0.8


def test_box_gas_spheres_do_not_overlap_and_fill_the_requested_area_fraction():
    scene, _, state = scenes.box_gas(30, packing=0.4)
    x, r = np.asarray(state.x, float), np.asarray(scene.radius, float)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 2 * r.max()
    w = scene.walls
    assert np.sum(math.pi * r ** 2) / ((w.right - w.left) * (w.top - w.bottom)) == pytest.approx(0.4, rel=1e-5)
    assert np.all((x - r[:, None] >= 0) & (x + r[:, None] <= w.right))


def test_zigzag_column_spheres_touch_their_neighbours_and_alternate_walls():
    scene, _, state = scenes.zigzag_column(7, d=1e-3, width_d=1.6)
    x = np.asarray(state.x, float)
    np.testing.assert_allclose(np.linalg.norm(np.diff(x, axis=0), axis=1), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(x[::2, 0], 0.5e-3, rtol=1e-6)
    np.testing.assert_allclose(x[1::2, 0], 1.6e-3 - 0.5e-3, rtol=1e-6)
    assert scene.walls.right == pytest.approx(1.6e-3) and scene.walls.bottom == 0.0


@pytest.mark.parametrize("width_d", [1.0, 2.0, 0.5])
def test_zigzag_column_width_outside_one_to_two_diameters_is_a_value_error(width_d):
    with pytest.raises(ValueError, match="width_d"):
        scenes.zigzag_column(5, width_d=width_d)

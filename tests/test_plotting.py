"""jaxgran.plotting on hand-made records (no solver run): what is drawn and computed."""

import numpy as np
import pytest

from jaxgran import plotting
from jaxgran.scenes import falling_pile


@pytest.fixture
def run():
    scene, _, state = falling_pile("b", n=40, bottom=False, relaxed=False)
    x0 = np.asarray(state.x, float)
    t = np.array([0.0, 1e-3, 2e-3])
    records = {
        "t": t, "t_bins": t,
        "x": np.stack([x0 - [0, 0.5 * 9.81 * s ** 2] for s in t]),
        "v": np.zeros((3, 40, 2)) + [0.0, -1.0],
        "omega": np.tile(np.where(np.arange(40) % 2, 10.0, -10.0), (3, 1)),
        "impacts": np.stack([np.zeros(40), np.arange(40)]).astype(np.int32),
    }
    return scene, records


def test_energies_match_the_hand_computed_sums(run):
    scene, rec = run
    m = np.asarray(scene.mass, float)
    r = np.asarray(scene.radius, float)
    e = plotting.energies(rec, scene)
    np.testing.assert_allclose(e["kinetic"], 0.5 * m.sum() * 1.0)
    np.testing.assert_allclose(e["rotational"], 0.5 * np.sum(0.4 * m * r ** 2 * 100.0))
    np.testing.assert_allclose(e["potential"], [9.81 * np.sum(m * rec["x"][k, :, 1]) for k in range(3)])


def test_snapshot_colours_by_impacts_show_the_bin_ending_at_each_frame(run):
    scene, rec = run
    rec = {**rec, "impacts": np.stack([np.full(40, 3), np.arange(40)]).astype(np.int32)}
    ax = plotting.plot_snapshots(rec, scene, [0.0, 1e-3, 2e-3], color_by="impacts")
    disks = [c for c in ax.collections if len(c.get_offsets()) == 40]
    np.testing.assert_array_equal(disks[0].get_array(), 0)            # no bin ends at t0
    np.testing.assert_allclose(disks[1].get_array(), 3.0)             # 1 ms bins: counts are per ms
    np.testing.assert_allclose(disks[2].get_array(), np.arange(40))


def test_snapshot_offsets_place_frames_one_box_width_plus_gap_apart(run):
    scene, rec = run
    lay = plotting.snapshot_offsets(rec, scene, [0.0, 1e-3, 2e-3], gap=1e-3)
    width = scene.walls.right - scene.walls.left
    np.testing.assert_allclose(lay.shifts, [0.0, width + 1e-3, 2 * (width + 1e-3)])
    assert lay.frames == [0, 1, 2]


def test_snapshots_draw_every_disk_in_every_frame_and_the_walls(run):
    scene, rec = run
    ax = plotting.plot_snapshots(rec, scene, [0.0, 2e-3], color_by="impacts", highlight=[5])
    disks = [c for c in ax.collections if len(c.get_offsets()) == 40]
    assert len(disks) == 2
    assert len(ax.lines) == 2 * 2                # left and right wall in each frame
    np.testing.assert_allclose(disks[1].get_array(), np.arange(40))


def test_snapshot_times_pick_the_nearest_recorded_frames(run):
    _, rec = run
    assert plotting.snapshot_indices(rec, [0.0, 0.0009, 0.0016, 5.0]) == [0, 1, 2, 2]


def test_energy_and_com_plots_draw_one_curve_per_quantity(run):
    scene, rec = run
    assert len(plotting.plot_energy(rec, scene).lines) == 3
    ax = plotting.plot_com_height(rec, scene)
    com, free = ax.lines
    np.testing.assert_allclose(com.get_ydata(), free.get_ydata() + 1e3 * np.asarray(rec["t"]), rtol=1e-9)


def test_missing_states_give_a_clear_error(run):
    scene, rec = run
    with pytest.raises(KeyError, match="states"):
        plotting.plot_snapshots({"t_bins": rec["t_bins"]}, scene, [0.0])


def test_library_modules_never_import_pyplot():
    import ast
    import pathlib

    import jaxgran

    for path in pathlib.Path(jaxgran.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [f"{node.module}.{a.name}" for a in node.names] if isinstance(node, ast.ImportFrom) else [])
            assert not any("pyplot" in n for n in names), f"{path.name} imports pyplot"


def test_snapshot_times_are_labelled_below_the_frames_not_over_the_particles(run):
    scene, rec = run
    ax = plotting.plot_snapshots(rec, scene, [0.0, 2e-3])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["t = 0 ms", "t = 2 ms"]
    assert not ax.texts


def test_a_highlighted_particle_is_circled_three_diameters_wide(run):
    scene, rec = run
    ax = plotting.plot_snapshots(rec, scene, [0.0], highlight=[5])
    rings = [c for c in ax.collections if len(c.get_offsets()) == 1]
    r = float(np.asarray(scene.radius)[5])
    assert sorted(float(c._widths[0]) for c in rings) == pytest.approx([r, 3 * r])  # EllipseCollection half-widths

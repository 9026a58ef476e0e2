"""jaxgran.figures on a small real event-driven run: each figure draws and returns its numbers."""

import numpy as np
import pytest
from matplotlib.figure import Figure

import jaxgran.ed
from jaxgran import figures, io
from jaxgran import observables as ob
from jaxgran.scenes import falling_pile

# 120 spheres = 6 rows (20, 19, ...); #60 is the right-most of row 3 (at the right wall) and
# #79, #98, #117 follow its upper-left diagonal, like the paper's #371, #390, #409, #428
DIAGONAL = (60, 79, 98, 117)
T_END = 0.02


@pytest.fixture(scope="module")
def run():
    scene, params, state = falling_pile("b", n=120, bottom=False)
    _, rec = jaxgran.ed.simulate(scene, params, state, T_END,
                                 record=("states", "impacts", "impulse", "wall_impulse"), every=1e-3)
    return scene, rec


def _check_saved(fig, data, tmp_path, name):
    assert isinstance(fig, Figure)
    png = io.atomic_savefig(fig, tmp_path / f"{name}.png")
    assert (tmp_path / f"{name}.png").stat().st_size > 1000 and png.endswith(".png")
    np.savez(tmp_path / f"{name}.npz", **data)
    with np.load(tmp_path / f"{name}.npz", allow_pickle=False) as f:
        assert set(f.files) == set(data)


def test_figure1_colours_each_snapshot_by_the_collisions_of_the_last_ms(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure1(rec, scene, (0.005, 0.01, 0.02), highlight=(60,))
    _check_saved(fig, data, tmp_path, "fig1")
    assert data["x"].shape == (3, 120, 2) and data["n_c"].shape == (3, 120)
    np.testing.assert_allclose(data["n_c"][1], rec["impacts"][9])          # the 1 ms bin [9, 10) ms
    np.testing.assert_allclose(data["z_highlight"][:, 0], rec["x"][[5, 10, 20], 59, 1])


def test_figure2_gives_v_z_and_the_papers_omega_r_of_one_particle(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure2(rec, scene, particle=60)
    _check_saved(fig, data, tmp_path, "fig2")
    np.testing.assert_allclose(data["v_z"], rec["v"][:, 59, 1])
    np.testing.assert_allclose(data["omega_r"], -rec["omega"][:, 59] * 5e-4, rtol=1e-6)
    np.testing.assert_allclose(data["free_fall"], -9.81 * rec["t"])


def test_figure3_gives_the_spins_of_the_diagonal(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure3(rec, scene, particles=DIAGONAL)
    _check_saved(fig, data, tmp_path, "fig3")
    np.testing.assert_allclose(data["omega"], rec["omega"][:, np.array(DIAGONAL) - 1])


def test_figure4_gives_collisions_per_ms_per_bin(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure4(rec, scene, particles=DIAGONAL)
    _check_saved(fig, data, tmp_path, "fig4")
    assert data["t"].shape == (20,) and data["n_c"].shape == (20, 4)
    np.testing.assert_allclose(data["n_c"], rec["impacts"][:, np.array(DIAGONAL) - 1])   # 1 ms bins
    assert fig.axes[0].get_yscale() == "log"


def test_figure5_layers_hold_every_particle_at_every_time(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure5(rec, scene, times=(0.005, 0.01, 0.015))
    _check_saved(fig, data, tmp_path, "fig5")
    n_layers = len(data["z_edges"]) - 1
    assert data["K"].shape == data["count"].shape == (3, n_layers)
    np.testing.assert_array_equal(data["count"].sum(axis=1), 120)
    mean_v2 = [np.mean(np.sum(rec["v"][k] ** 2, axis=1)) for k in (5, 10, 15)]
    np.testing.assert_allclose(np.nansum(data["K"] * data["count"], axis=1) / 120, mean_v2)


def test_figure6_pressure_sums_to_the_impulse_received_in_the_window(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure6(rec, scene, times=(0.0, 0.005, 0.01))
    _check_saved(fig, data, tmp_path, "fig6")
    assert data["pp"].shape == (3, len(data["z_edges"]) - 1)
    np.testing.assert_allclose(data["pp"].sum(axis=1), [rec["impulse"][k:k + 5].sum() for k in (0, 5, 10)])
    np.testing.assert_allclose(np.diff(data["z_edges"]), np.sqrt(3) * 1e-3, rtol=1e-6)


def test_figure7_gives_the_spin_map_and_the_velocity_change_of_the_last_ms(run, tmp_path):
    scene, rec = run
    fig, data = figures.figure7(rec, scene, (0.01, 0.015))
    _check_saved(fig, data, tmp_path, "fig7")
    np.testing.assert_array_equal(data["spin"], np.sign(rec["omega"][10]))
    assert data["dv"].shape == (2, 120, 2)
    np.testing.assert_allclose(data["dv"][1], rec["v"][15] - rec["v"][14] - np.array([0.0, -9.81]) * 1e-3,
                               atol=1e-12)


@pytest.mark.parametrize("bad", [0, 8, 2.0, True, "1"])
def test_an_unknown_figure_number_is_a_value_error_naming_it(bad):
    for ask in (figures.required_records, figures.required_every):
        with pytest.raises(ValueError, match=f"figure number.*{bad!r}"):
            ask(bad)


def test_figure5_draws_the_same_profiles_from_states_recorded_at_its_required_interval(run):
    # required_every(5) = 10 ms: every tenth frame of the 1 ms records must be enough
    scene, rec = run
    k = round(figures.required_every(5) / 1e-3)
    assert k > 1
    coarse = {key: rec[key][::k] for key in ("t", "x", "v", "omega")}
    times = (0.01, 0.02)
    _, fine = figures.figure5(rec, scene, times)
    _, thin = figures.figure5(coarse, scene, times)
    assert set(thin) == set(fine)
    for key in fine:
        np.testing.assert_array_equal(thin[key], fine[key], err_msg=key)


def test_figures_reject_times_that_are_not_output_times(run):
    scene, rec = run
    with pytest.raises(ValueError, match="not an output time"):
        figures.figure5(rec, scene, times=(0.0055,))


def test_figure_records_match_what_the_functions_need(run):
    scene, rec = run
    calls = {1: lambda r: figures.figure1(r, scene, (0.01,), highlight=(60,)),
             2: lambda r: figures.figure2(r, scene, 60), 3: lambda r: figures.figure3(r, scene, DIAGONAL),
             4: lambda r: figures.figure4(r, scene, DIAGONAL), 5: lambda r: figures.figure5(r, scene, (0.01,)),
             6: lambda r: figures.figure6(r, scene, (0.01,)), 7: lambda r: figures.figure7(r, scene, (0.01,))}
    assert set(calls) == set(figures.FIGURES)                    # every figure is checked
    names = {"states": ("t", "x", "v", "omega"), "impacts": ("impacts",), "impulse": ("impulse",),
             "wall_impulse": ("wall_impulse",)}
    for n, call in calls.items():
        keep = {"t_bins"} | {k for e in figures.required_records(n) for k in names[e]}
        call({k: v for k, v in rec.items() if k in keep})        # enough
        for entry in figures.required_records(n):
            with pytest.raises(ob.MissingRecordError):
                call({k: v for k, v in rec.items() if k in keep - set(names[entry])})


def test_figure1_says_on_the_figure_what_its_red_ticks_mark(run):
    scene, rec = run
    fig, _ = figures.figure1(rec, scene, (0.0, 0.01), highlight=(100,))
    label = fig.axes[0].get_xlabel()
    assert "red tick" in label and "#100" in label


def test_figure7_velocity_changes_have_a_scale_and_stay_inside_their_frame(run):
    from matplotlib.quiver import Quiver, QuiverKey

    scene, rec = run
    fig, data = figures.figure7(rec, scene, (0.01, 0.015))
    ax_b = fig.axes[1]
    keys = [a for a in ax_b.artists if isinstance(a, QuiverKey)]
    assert len(keys) == 1 and keys[0].text.get_text().endswith("m/s")
    quivers = [c for c in ax_b.collections if isinstance(c, Quiver)]
    assert len(quivers) == 2
    width = scene.walls.right - scene.walls.left
    to_px = ax_b.transData.transform
    for j, q in enumerate(quivers):     # frame j is drawn shifted by j (width + 0.3 width)
        box = q.get_clip_box()           # a rectangular clip path is kept as a box, in pixels
        assert box.x0 == pytest.approx(to_px((scene.walls.left + j * 1.3 * width, 0))[0], abs=1.0)
        assert box.x1 == pytest.approx(to_px((scene.walls.right + j * 1.3 * width, 0))[0], abs=1.0)

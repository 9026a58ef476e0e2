"""The paper's experiment end to end: ``jaxgran paper``, ``jaxgran crosscheck`` and ``jaxgran.paper``."""

import json
import os

import numpy as np
import pytest

from jaxgran import accuracy, cli, io, paper
from jaxgran.scenes import hex_lattice

N = 120          # six rows: small enough for seconds, big enough for every figure
WIDTH = 20.2e-3


def test_the_tracked_particles_are_the_papers_on_the_papers_pile():
    assert paper.paper_particles(1562) == (371, 390, 409, 428)


def test_a_small_pile_tracks_a_right_wall_sphere_and_its_upper_left_diagonal():
    numbers = paper.paper_particles(N)
    x = hex_lattice(N, WIDTH)
    first = x[numbers[0] - 1]
    row = x[np.isclose(x[:, 1], first[1])]
    assert first[0] == row[:, 0].max()                           # right-most of its row
    steps = np.diff(x[np.array(numbers) - 1], axis=0)
    np.testing.assert_allclose(steps, [[-0.505e-3, 0.505e-3 * np.sqrt(3)]] * 3, rtol=1e-9)   # 120 deg diagonal


def test_figure_times_are_the_papers_when_the_run_reaches_them():
    assert paper.figure_times(1, "b", 0.1, 1e-3) == (0.048, 0.056, 0.060, 0.068)
    assert paper.figure_times(6, "a", 0.055, 1e-3) == (0.02, 0.05)


def test_figure_times_of_a_short_run_lie_on_its_output_grid():
    times = paper.figure_times(5, "b", 0.01, 1e-3)
    assert len(times) >= 2 and max(times) <= 0.01
    np.testing.assert_allclose(np.array(times) / 1e-3, np.round(np.array(times) / 1e-3), atol=1e-9)


def test_paper_all_writes_seven_figures_their_data_and_the_run(tmp_path):
    assert cli.main(["paper", "--all", "--engine", "ed", "--n", str(N), "--t-end", "0.012",
                     "--out", str(tmp_path), "--quiet"]) == 0
    for k in range(1, 8):
        assert (tmp_path / f"figure{k}-b-ed.png").stat().st_size > 1000
        with np.load(tmp_path / f"figure{k}-b-ed.npz", allow_pickle=False) as f:
            assert json.loads(str(f["__meta__"]))["engine"] == "ed"
    _, rec, meta = io.load_run(tmp_path / "run-b-ed.npz")
    assert rec["x"].shape == (13, N, 2) and meta["preset"] == "b"


def test_paper_figure_with_the_cd_engine(tmp_path):
    # the run of the cross-check test below: one compilation for both
    assert cli.main(["paper", "--figure", "2", "--engine", "cd", "--n", str(N), "--t-end", "0.01",
                     "--out", str(tmp_path), "--quiet"]) == 0
    assert sorted(os.listdir(tmp_path)) == ["figure2-b-cd.npz", "figure2-b-cd.png", "run-b-cd.npz"]
    with np.load(tmp_path / "figure2-b-cd.npz", allow_pickle=False) as f:
        assert f["v_z"].shape == (11,)


@pytest.mark.parametrize("argv, match", [
    (["paper", "--figure", "8"], "invalid choice"),
    (["paper"], "required"),
    (["paper", "--all", "--dt", "3e-4"], "divide"),
    (["paper", "--all", "--t-end", "0.0105"], "milliseconds"),
    (["crosscheck", "--seeds", "0"], "seeds"),
])
def test_bad_paper_and_crosscheck_options_are_refused(argv, match, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2 and match in capsys.readouterr().err


def test_compare_of_a_run_with_itself_is_zero_distance():
    from jaxgran import ed, scenes
    scene, params, state = scenes.falling_pile("b", n=N)
    _, rec = ed.simulate(scene, params, state, 0.01, record=paper.RECORD, every=1e-3)
    out = paper.compare(rec, rec, scene, times=(0.004,), window=5e-3)
    assert out["com_z_max_diff"] == 0 and out["com_vz_max_diff"] == 0
    assert out["kinetic_l1_0.004"] == 0 and out["pressure_l1_0.004"] == 0
    assert out["fall_cd"] == out["fall_ed"] > 0


def test_the_engines_agree_on_the_first_milliseconds_of_the_fall():
    """Cross-check: the same relaxed pile, CD and ED, 10 ms.  Measured: the
    centre of mass falls 0.433 mm in both (to 0.2 um), the mean momentum
    transfer is 3.10 vs 3.09 particle weights, the side-wall impulse differs by
    10 %, K(z) by 1 %."""
    a = paper.run("b", "ed", n=N, t_end=0.01)
    b = paper.run("b", "cd", n=N, t_end=0.01)
    out = paper.compare(b[3], a[3], a[0], times=(0.005,))
    assert out["com_z_max_diff"] < 0.02 * out["fall_ed"]
    assert out["transfer_cd"] == pytest.approx(out["transfer_ed"], rel=0.03)
    assert out["wall_impulse_cd"] == pytest.approx(out["wall_impulse_ed"], rel=0.25)
    assert out["kinetic_l1_0.005"] < 0.05


def test_crosscheck_writes_its_table_plots_and_data(tmp_path):
    assert cli.main(["crosscheck", "--seeds", "2", "--n", str(N), "--t-end", "0.006", "--out", str(tmp_path),
                     "--quiet"]) == 0
    text = (tmp_path / "crosscheck-b.md").read_text()
    assert "| com_z_max_diff |" in text and "ED seed 1 vs ED seed 0" in text
    # the cross-check's ED is converged in tc (the accuracy chart's reference), not ED's 1e-5 s
    assert f"ED: TC model tc = {accuracy.REFERENCE_TC:g} s" in text
    assert (tmp_path / "crosscheck-b.png").stat().st_size > 1000
    with np.load(tmp_path / "crosscheck-b.npz", allow_pickle=False) as f:
        assert f["rows"].shape == (2, len(f["keys"]))

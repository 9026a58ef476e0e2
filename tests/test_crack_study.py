"""benchmarks/crack_study.py: the arch time it reports, and its outputs (issue 17)."""

import csv
import importlib.util
import math
import os

import numpy as np
import pytest

from jaxgran import scenes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _study():
    spec = importlib.util.spec_from_file_location("crack_study", os.path.join(ROOT, "benchmarks", "crack_study.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _records(impulse_of_t, n=40, t_end=0.1, every=1e-3):
    """A still column of n spheres whose every sphere receives impulse_of_t(t_bin_start) per bin."""
    scene, _, state = scenes.falling_pile("b", n=n, relaxed=False)
    t = np.round(np.arange(0.0, t_end + every / 2, every), 9)
    x = np.repeat(np.asarray(state.x, float)[None], len(t), axis=0)
    imp = np.array([[impulse_of_t(s)] * n for s in t[:-1]])
    return scene, {"t": t, "t_bins": t, "x": x, "impulse": imp}


def test_the_arch_time_is_the_first_ms_whose_layer_pressure_is_ten_times_the_20_to_25_ms_level():
    study = _study()
    scene, rec = _records(lambda s: 1e-9 * (1 + (s > 0.0405) * 10))
    assert study.arch_time(rec, scene) == pytest.approx(0.041)


def test_a_pile_whose_pressure_rises_less_than_tenfold_has_no_arch_time():
    study = _study()
    scene, rec = _records(lambda s: 1e-9 * (1 + (s >= 0.05) * 8))
    assert math.isnan(study.arch_time(rec, scene))


@pytest.mark.slow
def test_the_quick_study_writes_its_tables(tmp_path, monkeypatch):
    study = _study()
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path / "cache"))
    study.main(["--quick", "--out", str(tmp_path / "out")])
    assert sorted(os.listdir(tmp_path / "out")) == ["crack_runs.csv", "crack_table.csv", "crack_table.md"]
    with open(tmp_path / "out" / "crack_table.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["point"] for r in rows] == [p[1] for p in study.POINTS if p[1] in study.QUICK_POINTS]
    assert all(0 <= float(r["p_crack_0.1"]) <= 1 and r["seeds"] == "2" for r in rows)

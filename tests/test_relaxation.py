"""The paper's initial condition: the elastic smooth relaxation and its shipped and cached results."""

import math
import os

import numpy as np
import pytest

import jaxgran.ed
from jaxgran import State, relaxation, scenes
from jaxgran.scenes import PAPER_N, falling_pile, paper_index

D = 1e-3


def _rms(v):
    return math.sqrt(np.mean(np.sum(np.asarray(v, float) ** 2, axis=1)))


@pytest.fixture
def no_relaxing(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("relax() was called")
    monkeypatch.setattr(relaxation, "relax", refuse)


def test_the_default_relaxed_pile_ships_with_the_package(no_relaxing):
    scene, _, state = falling_pile("b")
    assert state.x.shape == (PAPER_N, 2)
    assert _rms(state.v) == pytest.approx(0.05, rel=1e-6)
    assert float(state.t) == 0.0 and not np.any(np.asarray(state.omega))
    assert scene.walls.bottom is None


def test_the_relaxed_pile_has_no_overlaps_and_stays_between_the_walls(no_relaxing):
    scene, _, state = falling_pile("a")
    x, r = np.asarray(state.x, float), float(scene.radius[0])
    assert np.all(x[:, 0] >= r - 1e-9) and np.all(x[:, 0] <= scene.walls.right - r + 1e-9)
    assert x[:, 1].min() >= r - 1e-9                                  # above the floor it relaxed on
    # nearest neighbours from a sorted sweep: no pair closer than d (float32 positions: 1e-7 relative)
    order = np.argsort(x[:, 1])
    xs = x[order]
    gaps = [np.min(np.linalg.norm(xs[i + 1:i + 60] - xs[i], axis=1)) for i in range(len(xs) - 1)]
    assert min(gaps) > D * (1 - 1e-6)


def test_particles_keep_their_lattice_numbers_after_relaxing(no_relaxing):
    _, _, state = falling_pile("b")
    _, _, lattice = falling_pile("b", relaxed=False)
    i = paper_index(371)
    dx = np.asarray(state.x, float)[i] - np.asarray(lattice.x, float)[i]
    assert np.hypot(*dx) < 0.5 * D                                    # #371 is still by the right wall


def test_the_relaxed_pile_is_stationary_under_elastic_smooth_dynamics(no_relaxing):
    """20 ms more of the relaxation's own dynamics, without the thermostat: the
    unrelaxed lattice heats from 0.05 to about 0.068 m/s as it settles; the
    relaxed pile keeps its energy and its density profile."""
    scene, _, state = falling_pile("b", bottom=True)
    final, _ = jaxgran.ed.simulate(scene, relaxation.SMOOTH_ELASTIC, state, 0.02, tc=0.0, record=())
    assert _rms(final.v) == pytest.approx(0.05, rel=0.08)
    edges = np.arange(0.0, 0.08, 2e-3)
    before = np.histogram(np.asarray(state.x)[:, 1], edges)[0]
    after = np.histogram(final.x[:, 1], edges)[0]
    assert np.abs(after - before).sum() / PAPER_N < 0.03


def test_the_unrelaxed_lattice_is_not_stationary():
    """The reference for the test above: the same check fails on the lattice."""
    scene, _, state = falling_pile("b", bottom=True, relaxed=False)
    final, _ = jaxgran.ed.simulate(scene, relaxation.SMOOTH_ELASTIC, state, 0.02, tc=0.0, record=())
    assert _rms(final.v) > 0.05 * 1.15


def test_relaxation_is_reproducible_from_the_seed():
    scene, _, lattice = falling_pile("b", n=60, bottom=True, relaxed=False)
    st = State(x=np.asarray(lattice.x, float), v=np.asarray(lattice.v, float), omega=np.zeros(60), t=0.0)
    a, info = relaxation.relax(scene, st, t_min=0.02)
    b, _ = relaxation.relax(scene, st, t_min=0.02)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.v, b.v)
    assert _rms(a.v) == pytest.approx(0.05, rel=1e-12) and info.t_relax >= 0.02


def test_a_new_seed_is_relaxed_once_then_read_from_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    calls = []
    real = relaxation.relax
    monkeypatch.setattr(relaxation, "relax", lambda *a, **k: calls.append(1) or real(*a, **k))
    first = falling_pile("b", n=60, seed=7)[2]
    again = falling_pile("a", n=60, seed=7)[2]            # the preset is not part of the key
    assert len(calls) == 1 and len(os.listdir(tmp_path)) == 1
    np.testing.assert_array_equal(np.asarray(first.x), np.asarray(again.x))
    other = falling_pile("b", n=60, seed=8)[2]
    assert len(calls) == 2 and not np.allclose(np.asarray(other.x), np.asarray(first.x))


def test_a_cache_file_from_another_key_is_not_used(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    falling_pile("b", n=60, seed=7)
    key = dict(n=60, seed=7, d=D, delta=0.01, width_d=20.2, v_rms=0.05)
    path = tmp_path / scenes.relaxed_file_name(key)
    with np.load(path) as f:
        data = dict(f)
    data["__meta__"] = np.array('{"key": {"n": 61}, "version": 1}')
    np.savez(path, **data)
    def recompute(*a, **k):
        raise RuntimeError("recomputed")
    monkeypatch.setattr(relaxation, "relax", recompute)
    with pytest.raises(RuntimeError, match="recomputed"):
        falling_pile("b", n=60, seed=7)


def test_an_unwritable_cache_warns_and_still_returns_the_relaxed_pile(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("JAXGRAN_CACHE", str(blocker / "cache"))
    with pytest.warns(UserWarning, match="could not cache"):
        _, _, state = falling_pile("b", n=40, seed=3)
    assert _rms(state.v) == pytest.approx(0.05, rel=1e-6)


def test_relax_raises_when_not_stationary_by_t_max():
    scene, _, lattice = falling_pile("b", n=60, bottom=True, relaxed=False)
    with pytest.raises(RuntimeError, match="not stationary"):
        relaxation.relax(scene, lattice, tol_density=1e-12, tol_energy=1e-12, t_max=0.03, t_min=0.0)


@pytest.mark.parametrize("kw, match", [({"v_rms": 0.0}, "v_rms"), ({"segment": -1e-3}, "segment"),
                                       ({"window": 1.5e-3}, "window"), ({"t_min": 1.0}, "t_min")])
def test_relax_rejects_bad_settings(kw, match):
    scene, _, lattice = falling_pile("b", n=20, bottom=True, relaxed=False)
    with pytest.raises(ValueError, match=match):
        relaxation.relax(scene, lattice, **kw)


def test_relax_needs_random_velocities():
    scene, _, lattice = falling_pile("b", n=20, bottom=True, relaxed=False, v_rms=0.0)
    with pytest.raises(ValueError, match="all zero"):
        relaxation.relax(scene, lattice)


def test_relax_progress_says_what_the_first_window_did_instead_of_an_infinite_change(capsys):
    scene, _, lattice = falling_pile("b", n=60, bottom=True, relaxed=False)
    with pytest.raises(RuntimeError):
        relaxation.relax(scene, lattice, tol_density=1e-12, tol_energy=1e-12, t_max=0.02, t_min=0.0,
                         progress=True)
    lines = capsys.readouterr().err.split("\r")
    first, second = [ln for ln in lines if ln.strip()][:2]
    assert "first 10 ms window" in first and "inf" not in first
    assert "density change" in second and "inf" not in second

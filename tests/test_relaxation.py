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


# ------------------------------------------------ protocol options (issue 17; defaults keep today's pile)


def _small_lattice(n=60):
    scene, _, lattice = falling_pile("b", n=n, bottom=True, relaxed=False)
    return scene, State(x=np.asarray(lattice.x, float), v=np.asarray(lattice.v, float), omega=np.zeros(n), t=0.0)


def test_relax_without_thermostat_keeps_the_elastic_dynamics_energy():
    """Elastic, smooth, no thermostat: kinetic + potential energy is conserved, so the
    final state's total energy equals the start's (the thermostat would pin v_rms instead)."""
    scene, st = _small_lattice()
    out, info = relaxation.relax(scene, st, thermostat=False, duration=0.02)
    m, g = np.asarray(scene.mass, float), 9.81
    energy = (lambda x, v: float(np.sum(m * (0.5 * np.sum(v ** 2, axis=1) + g * x[:, 1]))))
    assert energy(out.x, out.v) == pytest.approx(energy(st.x, st.v), rel=1e-9)
    assert _rms(out.v) != pytest.approx(0.05, rel=1e-3)
    assert info.v_rms_before_last_rescale == pytest.approx(_rms(out.v), rel=1e-12)


def test_relax_for_a_fixed_duration_stops_at_that_time_without_the_stationarity_test():
    scene, st = _small_lattice()
    _, info = relaxation.relax(scene, st, duration=0.007, tol_density=1e-12, tol_energy=1e-12)
    assert info.t_relax == pytest.approx(0.007) and math.isnan(info.density_change)


@pytest.mark.parametrize("kw, err, match", [({"duration": 0.0}, ValueError, "duration"),
                                            ({"duration": 1.5e-3 + 1e-4}, ValueError, "duration"),
                                            ({"thermostat": 1}, TypeError, "thermostat")])
def test_relax_rejects_bad_protocol_options(kw, err, match):
    scene, st = _small_lattice(20)
    with pytest.raises(err, match=match):
        relaxation.relax(scene, st, **kw)


def test_default_protocol_options_keep_the_shipped_pile(no_relaxing):
    a = falling_pile("b", thermostat=True, t_relax=None, settle=0.0)[2]
    b = falling_pile("b")[2]
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))


def test_each_protocol_option_is_its_own_cached_pile(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    base = np.asarray(falling_pile("b", n=60, seed=2)[2].x)
    for kw in (dict(thermostat=False), dict(t_relax=0.02)):
        other = np.asarray(falling_pile("b", n=60, seed=2, **kw)[2].x)
        assert not np.allclose(other, base), kw
    assert len(os.listdir(tmp_path)) == 3


def test_falling_pile_t_relax_relaxes_for_exactly_that_time(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    seen = []
    real = relaxation.relax
    monkeypatch.setattr(relaxation, "relax", lambda *a, **k: seen.append(k) or real(*a, **k))
    falling_pile("b", n=60, seed=2, t_relax=0.004, thermostat=False)
    assert seen[0]["duration"] == 0.004 and seen[0]["thermostat"] is False


def test_a_settled_pile_sinks_and_slows_under_its_dissipative_law(monkeypatch, tmp_path):
    """Settling on the floor with eps = 0.9 and friction: the centre of mass drops (the
    lattice compacts under gravity), the mechanical energy (which the elastic relaxation
    conserves) falls, and spins appear."""
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    _, _, relaxed_ = falling_pile("b", n=60, seed=2)
    scene, _, settled = falling_pile("b", n=60, seed=2, settle=0.01)
    m, r = np.asarray(scene.mass, float), np.asarray(scene.radius, float)

    def energy(st):
        x, v, w = (np.asarray(a, float) for a in (st.x, st.v, st.omega))
        return float(np.sum(m * (0.5 * np.sum(v ** 2, axis=1) + 9.81 * x[:, 1] + 0.5 * scene.q * (r * w) ** 2)))

    assert np.mean(np.asarray(settled.x)[:, 1]) < np.mean(np.asarray(relaxed_.x)[:, 1])
    assert energy(relaxed_) - energy(settled) > 0.5 * float(np.sum(m)) * _rms(relaxed_.v) ** 2 * 0.3
    assert np.any(np.asarray(settled.omega) != 0) and scene.walls.bottom is None


def test_the_settled_pile_depends_on_the_law_it_settled_under(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    a = np.asarray(falling_pile("b", n=60, seed=2, settle=0.005)[2].v)
    b = np.asarray(falling_pile("a", n=60, seed=2, settle=0.005)[2].v)
    assert not np.allclose(a, b)


@pytest.mark.parametrize("kw, err, match", [({"settle": -1.0}, ValueError, "settle"),
                                            ({"settle": 0.01, "relaxed": False}, ValueError, "settle"),
                                            ({"t_relax": 0.0}, ValueError, "t_relax"),
                                            ({"thermostat": "no"}, TypeError, "thermostat")])
def test_falling_pile_rejects_bad_protocol_options(kw, err, match):
    with pytest.raises(err, match=match):
        falling_pile("b", n=20, **kw)

"""The run contract (``jaxgran._run``): both engines return records of one layout,
read by the same observable code, on one time grid with one tolerance."""

import math

import numpy as np
import pytest

import jaxgran as jg
import jaxgran.ed
from jaxgran import _run
from jaxgran import observables as ob
from jaxgran.scenes import bouncing_ball, box_gas

H0, EPS, G, R = 5e-4, 0.8, 9.81, 0.5e-3   # one sphere dropped 0.5 mm on a floor: one impact at 10.1 ms
T_END, EVERY = 0.02, 1e-3


@pytest.fixture(scope="module")
def runs():
    scene, params, state = bouncing_ball(H0, eps=EPS)
    _, cd = jg.simulate(scene, params, state, jg.Solver(dt=1e-5), T_END, record=jg.RECORDABLE, every=EVERY)
    _, ed = jaxgran.ed.simulate(scene, params, state, T_END, record=jg.RECORDABLE, every=EVERY)
    return scene, {"cd": cd, "ed": ed}


def _measure(rec, scene):
    """The same code for either engine's records: no branch on the engine."""
    widths = np.diff(rec["t_bins"])
    e = ob.energies(rec, scene)
    return {
        "z_5ms": ob.centre_of_mass(rec, scene)["z"][ob.frame_index(rec, 5e-3)],
        "floor_impulse_over_weight": float(np.sum(ob.floor_load(rec, scene) * widths)),   # s
        "impacts": float(np.sum(ob.collision_rate(rec) * widths[:, None] * 1e3)),
        "energy_lost": float(e["total"][0] - e["total"][-1]),
        "max_overlap": float(rec["info"]["max_overlap"]),
    }


def test_both_engines_return_the_same_keys_shapes_and_info_statistics(runs):
    _, rec = runs
    cd, ed = rec["cd"], rec["ed"]
    assert sorted(cd) == sorted(ed)
    for key in sorted(set(cd) - {"info"}):
        # the contact rows (M, ...): M is what each engine saw (CD also the lasting contacts)
        same = slice(1, None) if key in _run.CONTACT_KEYS else slice(None)
        assert np.shape(cd[key])[same] == np.shape(ed[key])[same], key
        assert np.asarray(cd[key]).dtype.kind == np.asarray(ed[key]).dtype.kind, key
    for name in _run.INFO_KEYS:
        assert isinstance(cd["info"][name], float) and isinstance(ed["info"][name], float), name


def test_both_engines_record_on_the_same_time_grid(runs):
    _, rec = runs
    want = EVERY * np.arange(round(T_END / EVERY) + 1)
    for engine in ("cd", "ed"):
        np.testing.assert_allclose(rec[engine]["t_bins"], want, rtol=0, atol=1e-15, err_msg=engine)
        np.testing.assert_array_equal(rec[engine]["t"], rec[engine]["t_bins"])


@pytest.mark.parametrize("engine", ["cd", "ed"])
def test_one_observable_code_reads_either_engine_and_meets_the_closed_form(runs, engine):
    scene, rec = runs
    m = float(np.asarray(scene.mass)[0])
    v1 = math.sqrt(2 * G * H0)                                    # impact speed
    got = _measure(rec[engine], scene)
    assert got["z_5ms"] == pytest.approx(R + H0 - 0.5 * G * 5e-3 ** 2, rel=1e-6)
    assert got["floor_impulse_over_weight"] == pytest.approx(v1 * (1 + EPS) / G, rel=1e-3)
    assert got["impacts"] == pytest.approx(1.0)
    assert got["energy_lost"] == pytest.approx(0.5 * m * v1 ** 2 * (1 - EPS ** 2), rel=1e-2)
    assert got["max_overlap"] < 1e-3 * 2 * R


@pytest.mark.parametrize("dt", [None, 1e-5])
def test_a_run_length_within_a_thousandth_of_an_interval_is_whole_and_beyond_is_refused(dt):
    unit = dt or EVERY
    grid = _run.time_grid(0.0, T_END + 0.9e-3 * unit, EVERY, dt=dt)
    assert grid.n_intervals == 20
    with pytest.raises(ValueError, match="whole number"):
        _run.time_grid(0.0, T_END + 1.1e-3 * unit, EVERY, dt=dt)


def test_a_recording_interval_that_is_not_a_whole_number_of_steps_is_refused():
    with pytest.raises(ValueError, match="whole multiple of dt"):
        _run.time_grid(0.0, 0.03, 1.5e-5, dt=1e-5)


def test_the_clock_counts_ticks_from_a_start_on_the_grid_so_resumed_times_equal_uninterrupted_ones():
    whole = _run.time_grid(0.0, 0.1, 1e-3, dt=1e-5).edges()
    resumed = _run.time_grid(whole[37], 0.1, 1e-3, dt=1e-5).edges()
    np.testing.assert_array_equal(resumed, whole[37:])


def test_records_missing_an_info_statistic_are_refused():
    with pytest.raises(ValueError, match="wall_time_s"):
        _run.assemble((), np.zeros(1), {"max_overlap": 0.0})


def test_an_event_driven_run_with_a_progress_bar_is_the_same_run_cut_at_output_times(capfd):
    scene, params, state = box_gas(40, eps=0.9, mu=0.3, beta0=0.2, gravity=(0.0, -G))
    runs = [jaxgran.ed.simulate(scene, params, state, 0.02, record=jaxgran.ed.RECORDS, every=EVERY, progress=p)
            for p in (False, True)]
    assert "100%" in capfd.readouterr().err
    (plain, rec), (shown, rec_shown) = runs
    assert rec["info"]["n_collisions"] > 100
    for f in ("x", "v", "omega"):
        np.testing.assert_array_equal(getattr(shown, f), getattr(plain, f))
    for key in ("t_bins", "x", "v", "omega", "impacts", "impulse", "wall_impulse") + _run.CONTACT_KEYS:
        np.testing.assert_array_equal(rec_shown[key], rec[key], err_msg=key)
    # the collision log goes on across the engine calls (one per interval here), in the run's own frames
    frames = np.unique(rec_shown["contact_frame"])
    assert frames.min() >= 1 and frames.max() == 20 and len(frames) >= 15


def test_the_contacts_record_is_in_the_contract_and_both_engines_record_it(runs):
    assert "contacts" in _run.RECORDABLE and "contacts" in jaxgran.ed.RECORDS
    assert "contacts" in jg.RECORDABLE and _run.CD_LACKS == ()   # what jaxgran.simulate records
    _, rec = runs
    for engine in ("cd", "ed"):
        assert set(_run.CONTACT_KEYS) <= set(rec[engine]), engine
        # the impact at 10.1 ms: a floor contact in the interval (10, 11] ms, frame 11
        floor = rec[engine]["contact_j"] == -3
        assert 11 in rec[engine]["contact_frame"][floor].tolist(), engine
    # a name an engine lacks is still refused by name
    with pytest.raises(ValueError, match="the X engine.*contacts"):
        _run.normalise_record(("states", "contacts"), lacks=("contacts",), engine="the X engine")

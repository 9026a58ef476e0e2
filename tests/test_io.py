"""jaxgran.io: round trip, no pickle, atomic writes."""

import os

import numpy as np
import pytest

from jaxgran import io
from jaxgran.scenes import falling_pile


def _run(n=40, seed=0):
    """A final state and records shaped like jaxgran.simulate's output (no solver run)."""
    _, _, state = falling_pile("b", n=n, seed=seed, bottom=False, relaxed=False)
    rng = np.random.default_rng(seed)
    k = 3
    records = {
        "t_bins": np.arange(k + 1) * 1e-3, "t": np.arange(k + 1) * 1e-3,
        "x": rng.standard_normal((k + 1, n, 2)).astype(np.float32),
        "v": rng.standard_normal((k + 1, n, 2)).astype(np.float32),
        "omega": rng.standard_normal((k + 1, n)).astype(np.float32),
        "impacts": rng.integers(0, 5, (k, n)).astype(np.int32),
        "wall_impulse": rng.standard_normal((k, 4, 2)).astype(np.float32),
        "info": {"max_overlap": 3.5e-7, "max_residual": 1e-6, "regrowths": 2},
    }
    return state, records


def test_round_trip_restores_state_records_and_meta(tmp_path):
    state, records = _run()
    meta = {"preset": "b", "n": 40, "dt": 1e-5, "nested": {"ok": True}, "np_float": np.float64(0.5)}
    path = io.save_run(tmp_path / "run.npz", state, records, meta)
    st, rec, m = io.load_run(path)
    for f in ("x", "v", "omega"):
        np.testing.assert_array_equal(np.asarray(getattr(st, f)), np.asarray(getattr(state, f)))
        assert getattr(st, f).dtype == getattr(state, f).dtype
    assert float(st.t) == 0.0 and st.contacts is None
    assert sorted(rec) == sorted(records)
    for key in ("t", "t_bins", "x", "v", "omega", "impacts", "wall_impulse"):
        np.testing.assert_array_equal(rec[key], records[key])
        assert rec[key].dtype == records[key].dtype
    assert rec["info"] == records["info"]
    assert type(rec["info"]["regrowths"]) is int and type(rec["info"]["max_overlap"]) is float
    assert m == {**meta, "np_float": 0.5}


def test_saved_file_loads_without_pickle(tmp_path):
    state, records = _run()
    path = io.save_run(tmp_path / "run.npz", state, records, {"a": [1, 2]})
    with np.load(path, allow_pickle=False) as z:
        for key in z.files:
            assert z[key].dtype != object, key


def test_records_holding_python_objects_are_refused_before_writing(tmp_path):
    state, records = _run()
    records["bad"] = [object()]
    with pytest.raises(TypeError, match="bad"):
        io.save_run(tmp_path / "run.npz", state, records)
    assert os.listdir(tmp_path) == []


def test_meta_that_is_not_json_is_refused_before_writing(tmp_path):
    state, records = _run()
    with pytest.raises(TypeError):
        io.save_run(tmp_path / "run.npz", state, records, {"f": object()})
    assert os.listdir(tmp_path) == []


def test_failed_write_leaves_the_old_file_intact_and_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "run.npz"
    state, records = _run(seed=0)
    io.save_run(path, state, records, {"version": "old"})
    before = path.read_bytes()

    def broken_fsync(fd):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    state2, records2 = _run(seed=1)
    with pytest.raises(OSError, match="simulated"):
        io.save_run(path, state2, records2, {"version": "new"})
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["run.npz"]
    assert path.read_bytes() == before
    assert io.load_run(path)[2] == {"version": "old"}


def test_failed_first_write_leaves_no_file(tmp_path, monkeypatch):
    def broken_replace(src, dst):
        raise OSError("rename failed (simulated)")

    monkeypatch.setattr(os, "replace", broken_replace)
    state, records = _run()
    with pytest.raises(OSError, match="simulated"):
        io.save_run(tmp_path / "run.npz", state, records)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def test_save_creates_missing_directories(tmp_path):
    state, records = _run()
    path = io.save_run(tmp_path / "a" / "b" / "run.npz", state, records)
    assert os.path.isfile(path)


def test_atomic_savefig_writes_a_png(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.subplots().plot([0, 1], [1, 0])
    path = io.atomic_savefig(fig, tmp_path / "out" / "fig.png")
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(tmp_path / "out") == ["fig.png"]


def test_atomic_savefig_failure_keeps_the_old_figure(tmp_path):
    from matplotlib.figure import Figure

    path = tmp_path / "fig.png"
    fig = Figure()
    fig.subplots().plot([0, 1])
    io.atomic_savefig(fig, path)
    before = path.read_bytes()
    with pytest.raises(ValueError):
        io.atomic_savefig(fig, path, format="no-such-format")
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["fig.png"]


def test_a_run_file_written_before_checkpoints_existed_still_loads(tmp_path):
    # the first layout: no file kind, no record of which leaves were JAX arrays
    import json
    import jax

    layout = {"format": 1, "scalars": {"records/info/regrowths": "int"}, "empty": [], "none": [], "state": True}
    arrays = {"state/x": np.ones((2, 2), np.float32), "state/v": np.zeros((2, 2), np.float32),
              "state/omega": np.zeros(2, np.float32), "state/t": np.array(0.5, np.float32),
              "records/t": np.arange(3.0), "records/info/regrowths": np.array(2),
              "__meta__": np.array(json.dumps({"old": True})), "__layout__": np.array(json.dumps(layout))}
    np.savez(tmp_path / "old.npz", **arrays)
    state, rec, meta = io.load_run(tmp_path / "old.npz")
    assert isinstance(state.x, jax.Array) and isinstance(state.t, jax.Array) and float(state.t) == 0.5
    np.testing.assert_array_equal(rec["t"], np.arange(3.0))
    assert rec["info"] == {"regrowths": 2} and meta == {"old": True}

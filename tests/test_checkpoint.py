"""Long runs lose nothing: checkpoints hold the contact cache, and a run interrupted
at t1 and resumed reproduces the uninterrupted run bit for bit."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import io
from jaxgran.scenes import falling_pile

DT = 1e-5
EVERY = 10            # steps per recording interval
CHUNK = 50            # simulate's chunk_steps
N1, N2 = 110, 210     # the interruption and the end, in steps; N1 is not a multiple of CHUNK
RECORD = ("states", "impacts", "impulse", "wall_impulse")
CACHE_FIELDS = ("partner", "pn", "pt", "wall_pn", "wall_pt", "x_ref", "overflow", "x_lo")


def _scene():
    """60 touching spheres (3 rows) on a floor between walls, with friction, shaken a little.
    The small skin makes the neighbour list rebuild every few tens of steps."""
    scene, params, state = falling_pile("a", n=60, bottom=True, delta=0.0, v_rms=0.01, eps=0.5, relaxed=False)
    return scene, params, state, jg.Solver(dt=DT, sweeps=10, skin=2e-6)


def _simulate(state, n_end, **kw):
    scene, params, _, solver = _scene()
    return jg.simulate(scene, params, state, solver, n_end * DT, record=RECORD, every=EVERY * DT,
                       chunk_steps=CHUNK, **kw)


_RUNS = {}


def _runs(precision, tmp_dir):
    """(uninterrupted 0 -> N2, 0 -> N1, N1 -> N2 resumed from a checkpoint file), per precision."""
    if precision not in _RUNS:
        state0 = _scene()[2]
        whole = _simulate(state0, N2)
        first = _simulate(state0, N1)
        path = io.save_checkpoint(os.path.join(tmp_dir, f"t1-{precision}.npz"), first[0])
        resumed = _simulate(io.load_checkpoint(path)[0], N2)
        _RUNS[precision] = whole, first, resumed
    return _RUNS[precision]


@pytest.fixture(scope="module")
def tmp_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("checkpoints"))


def _eq(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b))


def test_the_interruption_falls_amid_lasting_contacts_and_rebuilds(precision, tmp_dir):
    # what makes the resume test hard: warm-start impulses carried across t1 and a
    # neighbour-list rebuild after it, with t1 inside one of the uninterrupted run's chunks
    (_, _), (at_t1, _), (end, _) = _runs(precision, tmp_dir)
    assert N1 % CHUNK != 0
    assert np.sum(np.asarray(at_t1.contacts.pn) > 0) > 20      # lasting pair contacts at t1
    assert np.sum(np.asarray(at_t1.contacts.wall_pn) > 0) > 5      # and wall contacts
    assert not _eq(at_t1.contacts.x_ref, end.contacts.x_ref)   # the list was rebuilt after t1


def test_resumed_run_reproduces_the_final_state_bit_for_bit(precision, tmp_dir):
    (whole, _), _, (resumed, _) = _runs(precision, tmp_dir)
    for f in ("x", "v", "omega"):
        assert getattr(resumed, f).dtype == getattr(whole, f).dtype == np.dtype(precision)
        assert _eq(getattr(resumed, f), getattr(whole, f)), f
    assert float(resumed.t) == float(whole.t) == N2 * DT
    for f in CACHE_FIELDS:
        assert _eq(getattr(resumed.contacts, f), getattr(whole.contacts, f)), f


def test_resumed_run_reproduces_the_records_after_t1_bit_for_bit(precision, tmp_dir):
    (_, rec), _, (_, rest) = _runs(precision, tmp_dir)
    k1 = N1 // EVERY
    for key in ("t", "x", "v", "omega", "t_bins"):
        assert _eq(rest[key], rec[key][k1:]), key
    for key in ("impacts", "impulse", "wall_impulse"):
        assert _eq(rest[key], rec[key][k1:]), key


def test_a_crashed_run_resumes_from_its_mid_run_checkpoint_bit_for_bit(precision, tmp_dir, monkeypatch):
    (whole, rec), _, _ = _runs(precision, tmp_dir)
    from jaxgran import _simulate as driver

    calls, real = [0], driver.rollout_jit

    def crash_on_third_chunk(*a, **kw):
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt("simulated crash")
        return real(*a, **kw)

    path = os.path.join(tmp_dir, f"mid-{precision}.npz")
    monkeypatch.setattr(driver, "rollout_jit", crash_on_third_chunk)
    with pytest.raises(KeyboardInterrupt):
        _simulate(_scene()[2], N2, checkpoint=path, checkpoint_every=0.0)
    monkeypatch.undo()
    state, meta = io.load_checkpoint(path)
    assert meta["t"] == float(state.t) == 2 * CHUNK * DT and meta["complete"] is False
    final, rest = _simulate(state, N2)
    for f in ("x", "v", "omega"):
        assert _eq(getattr(final, f), getattr(whole, f)), f
    k = 2 * CHUNK // EVERY
    for key in ("x", "v", "omega", "impulse", "wall_impulse"):
        assert _eq(rest[key], rec[key][k:]), key


def test_a_finished_run_leaves_its_final_state_as_checkpoint(tmp_path):
    path = tmp_path / "end.npz"
    final, _ = _simulate(_scene()[2], CHUNK, checkpoint=path)     # one chunk: compiled already
    saved, meta = io.load_checkpoint(path)
    assert meta["complete"] is True and meta["t"] == CHUNK * DT and meta["dt"] == DT
    assert _eq(saved.x, final.x) and _eq(saved.contacts.pn, final.contacts.pn)


def test_checkpoint_every_must_not_be_negative(tmp_path):
    scene, params, state, solver = _scene()
    with pytest.raises(ValueError, match="checkpoint_every"):
        jg.simulate(scene, params, state, solver, 10 * DT, checkpoint=tmp_path / "c.npz", checkpoint_every=-1.0)


# --- the file format -------------------------------------------------------------------------

def _cached_state():
    scene, _, state, solver = _scene()
    return jg.init_contacts(scene, state, solver)


def test_checkpoint_restores_every_cache_field_and_static_setting(tmp_path):
    state = _cached_state()
    state = state.replace(contacts=dataclasses.replace(
        state.contacts, pn=state.contacts.pn + 1.25))
    back, meta = io.load_checkpoint(io.save_checkpoint(tmp_path / "c.npz", state, {"run": "a"}))
    assert meta == {"run": "a"}
    assert type(back.contacts) is jg.ContactCache
    for f in dataclasses.fields(jg.ContactCache):
        a, b = getattr(back.contacts, f.name), getattr(state.contacts, f.name)
        if f.metadata.get("static"):
            assert a == b and type(a) is type(b), f.name
        else:
            assert isinstance(a, jax.Array) and a.dtype == b.dtype and _eq(a, b), f.name
    for f in ("x", "v", "omega"):
        assert _eq(getattr(back, f), getattr(state, f))


def test_checkpoint_without_contacts_round_trips(tmp_path):
    state = _scene()[2].replace(t=np.float64(0.25))
    back, _ = io.load_checkpoint(io.save_checkpoint(tmp_path / "c.npz", state))
    assert back.contacts is None and back.t == 0.25 and type(back.t) is np.float64


def test_checkpoint_loads_without_pickle(tmp_path):
    path = io.save_checkpoint(tmp_path / "c.npz", _cached_state())
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


@dataclasses.dataclass(frozen=True)
class FakeEngineState:
    """Shaped like the ED engine's checkpoint: NumPy arrays, scalars, static settings."""
    times: np.ndarray
    counts: np.ndarray
    t_last: np.float64
    n_events: int
    tc: float = dataclasses.field(default=1e-5, metadata={"static": True})
    order: tuple = dataclasses.field(default=(2, 0, 1), metadata={"static": True})


def test_any_registered_dataclass_round_trips_as_contacts(tmp_path, monkeypatch):
    monkeypatch.setitem(io.CONTACT_TYPES, "FakeEngineState", f"{__name__}:FakeEngineState")
    ed = FakeEngineState(times=np.linspace(0, 1, 5), counts=np.arange(5, dtype=np.int64),
                         t_last=np.float64(0.3), n_events=7)
    back, _ = io.load_checkpoint(io.save_checkpoint(tmp_path / "c.npz", _scene()[2].replace(contacts=ed)))
    c = back.contacts
    assert type(c) is FakeEngineState
    assert type(c.times) is np.ndarray and _eq(c.times, ed.times) and c.counts.dtype == np.int64
    assert type(c.t_last) is np.float64 and c.t_last == 0.3
    assert type(c.n_events) is int and c.n_events == 7
    assert c.tc == 1e-5 and c.order == (2, 0, 1)


def test_contacts_of_an_unregistered_type_are_refused_before_writing(tmp_path):
    ed = FakeEngineState(times=np.zeros(2), counts=np.zeros(2), t_last=np.float64(0), n_events=0)
    with pytest.raises(TypeError, match="FakeEngineState"):
        io.save_checkpoint(tmp_path / "c.npz", _scene()[2].replace(contacts=ed))
    assert os.listdir(tmp_path) == []


def test_an_unknown_contacts_type_in_a_file_raises_a_clear_error(tmp_path):
    path = io.save_checkpoint(tmp_path / "c.npz", _cached_state())
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    layout = json.loads(str(data["__layout__"]))
    layout["contacts"]["type"] = "NoSuchCache"
    data["__layout__"] = np.array(json.dumps(layout))
    np.savez(path, **data)
    with pytest.raises(ValueError, match="NoSuchCache"):
        io.load_checkpoint(path)


def test_run_files_and_checkpoints_are_not_confused(tmp_path):
    ckpt = io.save_checkpoint(tmp_path / "c.npz", _scene()[2])
    run = io.save_run(tmp_path / "r.npz", _scene()[2], {"t": np.zeros(1)})
    with pytest.raises(ValueError, match="load_checkpoint"):
        io.load_run(ckpt)
    with pytest.raises(ValueError, match="load_run"):
        io.load_checkpoint(run)


def test_a_float64_checkpoint_read_in_float32_raises(tmp_path, x64):
    path = io.save_checkpoint(tmp_path / "c.npz", _scene()[2])
    assert _scene()[2].x.dtype == np.float64
    jax.config.update("jax_enable_x64", False)
    with pytest.raises(ValueError, match="jax_enable_x64"):
        io.load_checkpoint(path)


def test_loading_a_cd_checkpoint_does_not_import_numba(tmp_path):
    path = io.save_checkpoint(tmp_path / "c.npz", _cached_state())
    code = ("import sys; from jaxgran import io; s, _ = io.load_checkpoint(sys.argv[1]); "
            "assert type(s.contacts).__name__ == 'ContactCache'; print('numba' in sys.modules)")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, cwd=root,
                         env={**os.environ, "PYTHONPATH": root}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_contact_dynamics_continues_from_an_event_driven_final_state():
    """The ED engine's final state carries its own engine state, not a contact
    cache: CD builds a fresh cache and continues (the cross-check's hand-over)."""
    import jaxgran.ed
    from jaxgran.scenes import box_gas

    scene, params, state = box_gas(30, packing=0.3, v_rms=0.05, gravity=(0.0, -9.81), mu=0.3, eps=0.9)
    mid, _ = jaxgran.ed.simulate(scene, params, state, 0.01)
    assert not isinstance(mid.contacts, jg.ContactCache)
    final, rec = jg.simulate(scene, params, mid, jg.Solver(dt=1e-5, sweeps=10), 0.012)
    assert float(final.t) == pytest.approx(0.012) and isinstance(final.contacts, jg.ContactCache)
    assert np.all(np.isfinite(np.asarray(final.x)))
    m = np.asarray(scene.mass, float)

    def energy(st):   # translational + rotational (I = 2/5 m r^2) + potential, J
        v, w = np.asarray(st.v, float), np.asarray(st.omega, float)
        r = np.asarray(scene.radius, float)
        return float(np.sum(0.5 * m * np.sum(v * v, 1) + 0.2 * m * r * r * w * w + m * 9.81 * np.asarray(st.x)[:, 1]))
    assert energy(final) <= energy(mid) * (1 + 1e-5)          # eps < 1: the hand-over injects no energy

"""Progress bars (both engines) and the chunk pacing behind them."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _progress, ed


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def run_chunks(pacer, clock, seconds_per_unit, chunks, compile_s=0.0, remaining=10 ** 6):
    sizes, seen = [], set()
    for _ in range(chunks):
        size = pacer.size
        sizes.append(size)
        pacer.start()
        clock.now += size * seconds_per_unit + (compile_s if size not in seen else 0.0)
        seen.add(size)
        pacer.done(size, remaining)
    return sizes


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(_progress.time, "perf_counter", c)
    return c


def test_slow_chunks_shrink_once_by_a_power_of_two_after_the_first_timed_chunk(clock):
    # 0.1 s per interval: 40 intervals take 4 s; a second's chunk is a quarter of that
    sizes = run_chunks(_progress.Pacer(40, compiles=True), clock, 0.1, 5, compile_s=5.0)
    assert sizes == [40, 40, 10, 10, 10]


def test_fast_chunks_grow_but_never_change_twice(clock):
    # 10 intervals take 0.01 s: a second's chunk is 100 times longer, 128 as a power of two
    sizes = run_chunks(_progress.Pacer(10, compiles=True), clock, 1e-3, 5, compile_s=1.0)
    assert sizes == [10, 10, 1280, 1280, 1280]


def test_a_chunk_near_a_second_is_left_alone(clock):
    assert run_chunks(_progress.Pacer(10, compiles=True), clock, 0.05, 4, compile_s=5.0) == [10] * 4   # 0.5 s


def test_a_short_rest_of_the_run_does_not_pay_for_a_compilation(clock):
    sizes = run_chunks(_progress.Pacer(40, compiles=True), clock, 0.1, 3, compile_s=5.0, remaining=10)
    assert sizes == [40, 40, 40]


def test_a_chunk_length_the_user_chose_is_kept(clock):
    assert run_chunks(_progress.Pacer(40, compiles=True, fixed=True), clock, 0.1, 4) == [40] * 4


def test_without_compilation_every_chunk_resizes_the_next(clock):
    assert run_chunks(_progress.Pacer(1, compiles=False), clock, 0.01, 3) == [1, 100, 100]


def small():
    # the scene and run of test_validation's accepted case, so the compiled chunk is shared
    scene = jg.Scene(radius=jnp.full(2, 5e-4), mass=jnp.full(2, 1e-3), walls=jg.Walls(left=0.0, right=1e-2))
    state = jg.State(jnp.array([[5e-4, 1e-3], [5e-3, 1e-3]]), jnp.zeros((2, 2)), jnp.zeros(2))
    return scene, jg.Params(eps=0.9, mu=0.5, beta0=0.2), state, jg.Solver(dt=1e-5, sweeps=2)


def test_simulate_shows_a_bar_with_the_eta_on_request(capsys):
    jg.simulate(*small(), 1e-4, progress=True)
    err = capsys.readouterr().err
    assert "jaxgran.simulate" in err and "10/10" in err and "<00:00" in err


def test_simulate_is_silent_when_progress_is_off(capsys):
    jg.simulate(*small(), 1e-4, progress=False)
    assert capsys.readouterr().err == ""


def test_a_bad_progress_value_is_rejected():
    with pytest.raises(TypeError, match="progress"):
        jg.simulate(*small(), 1e-4, progress="yes")


def ed_scene():
    r = 5e-4
    scene = jg.Scene(radius=np.full(3, r), mass=np.full(3, 1e-3), walls=jg.Walls(left=0.0, right=1e-2, bottom=0.0))
    x = np.array([[2e-3, 3e-3], [4e-3, 5e-3], [6e-3, 2e-3]])
    v = np.array([[0.1, 0.0], [-0.2, 0.05], [0.0, 0.3]])
    return scene, jg.Params(eps=0.8, mu=0.3, beta0=0.2), jg.State(x, v, np.zeros(3))


def test_ed_shows_a_bar_of_simulated_time(capsys):
    ed.simulate(*ed_scene(), 0.02, every=0.01, progress=True)
    err = capsys.readouterr().err
    assert "jaxgran.ed.simulate" in err and "ms" in err


@pytest.mark.parametrize("every", [0.001, 0.005])
def test_ed_cut_into_one_interval_per_call_leaves_every_record_bit_identical(monkeypatch, every):
    record = ("states", "impacts", "impulse", "wall_impulse")
    _, whole = ed.simulate(*ed_scene(), 0.02, every=every, record=record, progress=False)   # one engine call
    monkeypatch.setattr(_progress.Pacer, "done", lambda self, *a: None)    # the pacer keeps one interval per call
    _, cut = ed.simulate(*ed_scene(), 0.02, every=every, record=record, progress=True)
    for key in ("x", "v", "omega", "impacts", "impulse", "wall_impulse"):
        np.testing.assert_array_equal(whole[key], cut[key], err_msg=key)
    counts = lambda rec: (rec["info"]["n_collisions"], rec["info"]["n_wall_collisions"])
    assert counts(whole) == counts(cut) and sum(counts(whole)) > 0

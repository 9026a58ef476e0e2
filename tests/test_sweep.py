"""jaxgran.grid and jaxgran.sweep: the grid helper, one compilation for a whole grid,
members equal to their single runs, an overflow in one member only, .sel and the npz
round trip.  The sharded run on fake devices is tests/test_sweep_sharding.py."""

import logging
import types

import jax
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _native, observables, scenes, sweeps

N = 20
T_END, EVERY = 1e-3, 5e-4
SOLVER = jg.Solver(dt=1e-5, sweeps=10)
# vmapped members were seen to differ from their single runs by ~6e-6 m over 200 steps of
# a dense pile (buffers padded differently, so sums in another order); this is that
# float32 round-off level, far below a sphere's radius (5e-4 m)
MEMBER_TOL = 1e-5


@pytest.fixture(scope="module")
def pile():
    return scenes.falling_pile("b", n=N, relaxed=False)


class _Compiles(logging.Handler):
    """Counts XLA compilations of the sweep's chunk program (jax_log_compiles)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.n = 0

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling") and "_sweep_chunk" in msg.split(" with ")[0]:
            self.n += 1


def _counting(fn):
    h = _Compiles()
    log = logging.getLogger("jax")
    log.addHandler(h)
    try:
        with jax.log_compiles(True):
            out = fn()
    finally:
        log.removeHandler(h)
    return out, h.n


@pytest.fixture(scope="module")
def grid_run(pile):
    scene, params, state = pile
    p, c = jg.grid(base=params, mu_wall=[0.1, 0.4, 0.7, 1.0], eps=[0.8, 0.85, 0.9, 0.95])
    res, n = _counting(lambda: jg.sweep(scene, (p, c), state, SOLVER, T_END, every=EVERY,
                                        observe=("states", "com", "wall_impulse", "first_crack"), progress=False,
                                        batching="map"))
    return p, c, res, n


# --------------------------------------------------------------------------------------- grid

def test_grid_is_the_outer_product_with_defaults_and_wall_values():
    p, c = jg.grid(mu=[0, 0.5], eps=[0.8, 0.9, 1.0])
    assert list(c) == ["mu", "eps"]
    np.testing.assert_array_equal(c["mu"], [0, 0, 0, 0.5, 0.5, 0.5])      # last name fastest
    np.testing.assert_array_equal(c["eps"], [0.8, 0.9, 1.0] * 2)
    np.testing.assert_array_equal(p.mu_wall, c["mu"])                      # mu alone sets mu_wall
    np.testing.assert_array_equal(p.eps_wall, c["eps"])
    np.testing.assert_array_equal(p.beta0, np.full(6, jg.Params().beta0))  # unnamed: the default
    p2, _ = jg.grid(mu=[0.5, 1.0], mu_wall=[2.0])
    np.testing.assert_array_equal(p2.mu_wall, [2.0, 2.0])                  # given: kept
    base = jg.Params(eps=0.96, eps_wall=0.92, mu=0.5, mu_wall=1.0, beta0=0.2)
    p3, _ = jg.grid(base=base, mu_wall=[0.0, 5.0])
    np.testing.assert_array_equal(p3.eps_wall, [0.92, 0.92])
    np.testing.assert_array_equal(p3.mu, [0.5, 0.5])


@pytest.mark.parametrize("kw, err, word", [
    ({"nu": [1.0]}, ValueError, "nu"),
    ({"eps": [0.5, 1.5]}, ValueError, "1.5"),
    ({"mu": [-1.0]}, ValueError, "mu"),
    ({"mu": []}, ValueError, "mu"),
    ({"mu": ["a"]}, TypeError, "'a'"),
    ({}, ValueError, "at least one"),
])
def test_grid_rejects_bad_names_and_values_naming_them(kw, err, word):
    with pytest.raises(err, match=word):
        jg.grid(**kw)


def test_sweep_rejects_bad_observables_and_seed_shapes(pile):
    scene, params, state = pile
    with pytest.raises(ValueError, match="bogus"):
        jg.sweep(scene, params, state, SOLVER, T_END, observe=("bogus",))
    with pytest.raises(ValueError, match="seeds"):
        jg.sweep(scene, params, state, SOLVER, T_END, seeds=[0, 1])


# --------------------------------------------------------------------------------------- sweep

def test_a_4x4_grid_compiles_once_and_new_values_compile_nothing(pile, grid_run):
    scene, params, state = pile
    _, _, res, n_first = grid_run
    assert n_first == 1
    p, c = jg.grid(base=params, mu_wall=[0.2, 0.3, 0.5, 2.0], eps=[0.7, 0.75, 0.97, 0.99])
    res2, n_second = _counting(lambda: jg.sweep(scene, (p, c), state, SOLVER, T_END, every=EVERY,
                                                observe=("states", "com", "wall_impulse", "first_crack"),
                                                progress=False))
    assert n_second == 0
    assert res2.size == 16 and not np.array_equal(res2.final.x, res.final.x)


@pytest.mark.slow   # compiles the single run's program too (~10 s)
def test_members_equal_their_single_runs(pile, grid_run):
    scene, params, state = pile
    p, c, res, _ = grid_run
    assert res.observed["x"].shape == (16, 3, N, 2) and res.observed["com"].shape == (16, 3, 2)
    assert res.observed["wall_impulse"].shape == (16, 2, 4, 2) and res.observed["first_crack"].shape == (16,)
    np.testing.assert_allclose(res.t, [0, 5e-4, 1e-3])
    for b in (0, 13):
        fin, rec = jg.simulate(scene, sweeps.member_params(p, b), state, SOLVER, T_END, every=EVERY,
                               record=("states", "wall_impulse"), progress=False)
        assert np.abs(rec["x"] - res.observed["x"][b]).max() <= MEMBER_TOL
        np.testing.assert_allclose(res.observed["wall_impulse"][b], rec["wall_impulse"], rtol=1e-4, atol=1e-9)
        com = observables.centre_of_mass(rec, scene)
        np.testing.assert_allclose(res.observed["com"][b, :, 1], com["z"], atol=MEMBER_TOL)
        assert np.abs(np.asarray(fin.x) - res.final.x[b]).max() <= MEMBER_TOL
    # the members differ from each other: the wall friction acts
    wi = res.observed["wall_impulse"]
    assert np.abs(wi[0] - wi[15]).max() > 0.05 * np.abs(wi[15]).max() > 0


@pytest.mark.slow   # compiles the vmapped program too (~30 s); the default job runs batching="map" (one CPU)
def test_vmapped_and_mapped_members_agree(pile, grid_run):
    scene, _, state = pile
    p, c, res, _ = grid_run
    vres = jg.sweep(scene, (p, c), state, SOLVER, T_END, every=EVERY, observe=("states",), progress=False,
                    batching="vmap")
    assert np.abs(vres.observed["x"] - res.observed["x"]).max() <= MEMBER_TOL


def test_members_that_start_from_one_state_are_sized_and_built_once(pile, monkeypatch):
    from jaxgran import _step
    scene, params, state = pile
    other = np.asarray(state.x) + np.array([1e-4, 0.0], np.float32)        # another start
    xs = np.stack([state.x, state.x, other, state.x])
    batch = jg.State(x=xs, v=np.stack([state.v] * 4), omega=np.stack([state.omega] * 4), t=0.0)
    calls = []
    real = _step.allocate
    monkeypatch.setattr(_step, "allocate", lambda x, *a, **kw: calls.append(np.asarray(x)) or real(x, *a, **kw))
    cache = _step.allocate_members(scene, batch, SOLVER)
    assert len(calls) == 4                          # a sizing trial and a build for each of 2 distinct states
    same = lambda i, j: all(np.array_equal(np.asarray(a)[i], np.asarray(a)[j]) for a in jax.tree_util.tree_leaves(cache))
    assert same(0, 1) and same(0, 3) and not same(0, 2)


CPU, GPU = types.SimpleNamespace(platform="cpu"), types.SimpleNamespace(platform="gpu")


def test_auto_batching_vmaps_one_cpu_device_whose_members_share_the_cores(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: True)
    assert sweeps.auto_batching([CPU], SOLVER, 16, cores=2) == "vmap"


def test_auto_batching_maps_on_a_cpu_device_per_core(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: True)
    assert sweeps.auto_batching([CPU, CPU], SOLVER, 16, cores=2) == "map"


def test_auto_batching_maps_a_single_member_per_device(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: True)
    assert sweeps.auto_batching([CPU], SOLVER, 1, cores=2) == "map"


def test_auto_batching_maps_where_numbas_threads_cannot_be_shared(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: False)
    assert sweeps.auto_batching([CPU], SOLVER, 16, cores=2) == "map"


def test_auto_batching_maps_the_vectorised_sweeps_on_cpu(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: True)
    assert sweeps.auto_batching([CPU], SOLVER.replace(kernel="xla"), 16, cores=2) == "map"


def test_auto_batching_vmaps_on_accelerators(monkeypatch):
    monkeypatch.setattr(_native, "member_threads", lambda: False)
    assert sweeps.auto_batching([GPU, GPU], SOLVER, 1, cores=2) == "vmap"


def test_an_unknown_batching_is_a_value_error_naming_it(pile):
    scene, params, state = pile
    with pytest.raises(ValueError, match="'loop'"):
        jg.sweep(scene, params, state, SOLVER, T_END, batching="loop")


def test_sel_and_the_npz_round_trip(grid_run, tmp_path):
    _, c, res, _ = grid_run
    one = res.sel(mu_wall=0.4, eps=0.9)
    b = int(np.flatnonzero((c["mu_wall"] == 0.4) & (c["eps"] == 0.9))[0])
    assert one.size == 1
    np.testing.assert_array_equal(one.observed["x"][0], res.observed["x"][b])
    assert res.sel(eps=0.8).size == 4
    with pytest.raises(ValueError, match="0.33"):
        res.sel(eps=0.33)
    with pytest.raises(ValueError, match="nu"):
        res.sel(nu=1.0)
    path = res.to_npz(tmp_path / "sweep.npz")
    with np.load(path, allow_pickle=False) as z:
        assert len(z.files) > 0
    back = jg.SweepResult.from_npz(path)
    assert list(back.coords) == list(res.coords)
    for k in res.coords:
        np.testing.assert_array_equal(back.coords[k], res.coords[k])
    for k in res.observed:
        np.testing.assert_array_equal(back.observed[k], res.observed[k])
    np.testing.assert_array_equal(back.final.x, res.final.x)
    np.testing.assert_array_equal(back.sel(mu_wall=0.4, eps=0.9).observed["x"], one.observed["x"])


@pytest.mark.slow   # three programs to compile: two buffer sizes batched, one single (~60 s)
def test_an_overflow_in_one_member_regrows_and_redoes_the_chunk_for_all(pile):
    scene, params, state = pile
    # member 0: the lattice row (neighbours 1.01 d apart); member 1: the same spheres
    # spread apart in height, with no neighbour at all
    x = np.asarray(state.x, np.float64)
    spread = x.copy()
    spread[:, 1] = x[:, 1] + 1.5e-3 * np.arange(N)
    stacked = jg.State(x=np.stack([x, spread]), v=np.stack([np.asarray(state.v)] * 2), omega=np.zeros((2, N)), t=0.0)
    solver = SOLVER.replace(max_neighbors=1)   # the row of N = 20 has two neighbours each: too few for it only
    res = jg.sweep(scene, params, stacked, solver, 2e-4, seeds=[0, 1], every=1e-4, observe="states",
                   progress=False)
    assert res.info["regrowths"] >= 1
    np.testing.assert_array_equal(res.coords["seed"], [0, 1])
    # the references: single runs with buffers that never overflow (one program for both)
    for b, x0 in enumerate((x, spread)):
        _, rec = jg.simulate(scene, params, jg.State(x=x0, v=state.v, omega=state.omega), SOLVER, 2e-4,
                             every=1e-4, progress=False)
        assert np.abs(rec["x"] - res.observed["x"][b]).max() <= MEMBER_TOL

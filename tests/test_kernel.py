"""The compiled sweep loop (``Solver(kernel="numba")``, ``jaxgran._native``), which computes
the pairs' slots itself from their positions, makes the very updates of the vectorised
colour passes (``kernel="xla"``) over XLA's slots, with the warm start before them and the
impacts' shift after: the same impacts, impulses and shift to float round-off on the
paper's pile (a gap's rounding allowed where it matters), and under ``vmap`` each member's
own result (its derivatives: ``test_adjoint``)."""

import dataclasses
import os

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _loop, _native, _solver, _step
from jaxgran.scenes import box_gas, falling_pile

DT = 2e-5
XLA = jg.Solver(dt=DT, sweeps=20, kernel="xla", compact=1.0)


@functools.lru_cache(maxsize=None)
def released_pile():
    """The paper's pile (preset b) at its release: 446 impacts, wall contacts."""
    scene, params, state = falling_pile("b")
    return scene, params, jg.init_contacts(scene, state, XLA)


@functools.partial(jax.jit, static_argnums=(3, 4))
def prepared(scene, params, state, solver, friction=True):
    """(start velocities, spins, pair slots, wall slots, warm start, (free velocities,
    spins)) of one step."""
    prep = _step.prepare_contacts(scene, params, state, solver, friction)
    v0, w0 = _step.start_velocities(scene, state, solver, friction, prep)
    c = prep.cache
    # what the loop from positions takes instead of the pair slots: the cache's pairs and
    # impulses, the positions (and their low-order part) and the start velocities
    at = (c.partner, state.x, c.x_lo if _solver.compensated(state.x) else None, state.v, (c.pn, c.pt) + prep.warm[2:])
    return v0, w0, prep.pairs, prep.walls, prep.warm, (_step.free_velocities(scene, state, solver), state.omega), at


@functools.partial(jax.jit, static_argnames=("q", "kernel", "sweeps", "tol", "friction", "v_rest"))
def solved(args, params, mass, radius, q, *, kernel, sweeps=20, tol=0.0, friction=True, v_rest=None):
    """The step's solution by ``kernel``: the loop ("numba", ``_native.gauss_seidel_at``:
    from the positions and the free velocities, see ``by_the_loop``), or the vectorised
    passes over XLA's slots from the start velocities and then ``_solver.impact_shift``."""
    v0, w0, pairs, walls, warm, (v_free, omega), at = args
    if kernel == "numba":
        partner, x, x_lo, v, warm_at = at
        sol, impact, overlap = _native.gauss_seidel_at(v_free, omega, partner, x, x_lo, v, walls, warm_at, params, mass,
                                                       radius, q, sweeps, tol, friction, 0.2, DT, v_rest)
        return sol._replace(pair_impact=impact, pair_overlap=overlap)
    sol = _solver.gauss_seidel(v0, w0, pairs, walls, warm, params, mass, radius, q, sweeps, tol, friction, 0.2, DT)
    return sol._replace(shift=_solver.impact_shift(pairs, walls, sol.impulses, 1 / mass, DT))


def by_the_loop(args, params, scene, **kw):
    """``solved`` by the step's loop."""
    return solved(args, params, scene.mass, scene.radius, scene.q, kernel="numba",
                  v_rest=_step.resting_speed(scene, XLA), **kw)


def by_the_passes(args, params, scene, **kw):
    """``solved`` by the vectorised passes."""
    return solved(args, params, scene.mass, scene.radius, scene.q, kernel="xla", **kw)


def assert_round_off(a, b, rel=1e-5, gap=0.0):
    """Each array of solution ``a`` equals ``b``'s to ``rel`` of its largest value (the
    residual, a velocity change, to ``rel`` of the largest velocity); with ``gap`` (m, the
    slots' gaps' round-off: ``gap_round_off``) the shift also to 4 gap and the split
    velocity to 4 gap / dt."""
    scale_v = float(jnp.max(jnp.abs(a.vel)))
    assert abs(float(a.residual) - float(b.residual)) <= rel * scale_v
    assert int(a.sweeps) == int(b.sweeps)
    for name in ("vel", "omega", "v_split", "impulses", "shift"):
        for x, y in zip(jax.tree_util.tree_leaves(getattr(a, name)), jax.tree_util.tree_leaves(getattr(b, name)),
                        strict=True):
            x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
            scale = np.max(np.abs(x), initial=0.0)
            extra = 4 * gap * {"v_split": 1 / DT, "shift": 1.0}.get(name, 0.0)
            np.testing.assert_allclose(y, x, rtol=0, atol=rel * scale + extra + 1e-30, err_msg=name)


def gap_round_off(scene, dtype=jnp.float32):
    """m: one rounding of a gap, ulp(2 r).  The loop from positions computes the gaps
    itself, to an ulp or two of XLA's; where a gap is (nearly) closed, the overlap
    correction's split velocity follows it at 1/dt, and an impact's time of impact (a
    root of d^2 - (r_a + r_b)^2, which cancels) at 1/|u_n|, and with it the impact's
    shift at its velocity change over |u_n|: about one rounding of the gap too."""
    return float(jnp.finfo(dtype).eps) * 2 * float(jnp.max(scene.radius))


def warm_everywhere(state):
    """``state`` with last step's impulses at every slot of its cache, equal at a pair's
    two slots, as a step leaves them."""
    c = state.contacts
    return state.replace(contacts=dataclasses.replace(
        c, pn=jnp.full_like(c.pn, 1e-7), pt=jnp.full_like(c.pt, -3e-8), wall_pn=jnp.full_like(c.wall_pn, 2e-7),
        wall_pt=jnp.full_like(c.wall_pt, 4e-8)))


def assert_the_loop_equals_the_passes(args, params, scene, rel=1e-5, dtype=jnp.float32, **kw):
    """The loop against the vectorised passes over XLA's slots: the solution to round-off
    (``assert_round_off``, a gap's rounding allowed), the same impacts and the same largest
    overlap; returns (passes' solution, loop's solution)."""
    a, b = by_the_passes(args, params, scene, **kw), by_the_loop(args, params, scene, **kw)
    assert_round_off(a, b, rel=rel, gap=gap_round_off(scene, dtype))
    assert_the_slots_flags(b, args)
    return a, b


def assert_the_slots_flags(b, args):
    """The loop from positions found the same impacts and the same largest overlap as the
    slots (``_solver.pair_contacts``), to an ulp of a gap."""
    pairs = args[2]
    np.testing.assert_array_equal(np.asarray(b.pair_impact), np.asarray(pairs.impact))
    overlap = float(jnp.max(jnp.where(pairs.near, -pairs.gap, 0), initial=0.0))
    assert abs(float(b.pair_overlap) - overlap) <= 4 * float(jnp.finfo(pairs.gap.dtype).eps) * 1e-3


def test_numba_kernel_equals_the_vectorised_passes_at_the_release():
    scene, params, state = released_pile()
    args = prepared(scene, params, state, XLA)
    assert int(jnp.sum(args[2].impact)) > 100 and int(jnp.sum(args[3].valid)) > 0
    a, b = assert_the_loop_equals_the_passes(args, params, scene)
    assert float(jnp.max(a.impulses[2])) > 0          # the walls took part
    assert float(b.pair_overlap) > 0


def test_numba_kernel_equals_the_vectorised_passes_without_friction():
    scene, params, state = released_pile()
    args = prepared(scene, params, state, XLA, False)
    _, b = assert_the_loop_equals_the_passes(args, params, scene, friction=False)
    # friction off: no tangential impulse and no spin change is computed
    np.testing.assert_array_equal(np.asarray(b.omega), np.asarray(args[5][1]))
    assert not np.any(np.asarray(b.impulses[1]))


@pytest.mark.slow
def test_numba_kernel_equals_the_vectorised_passes_in_float64(x64):
    scene, params, state = falling_pile("b", n=200, relaxed=False)
    solver = XLA.replace(sweeps=10)
    state = jg.init_contacts(scene, state, solver)
    state, _ = jg.simulate(scene, params, state, solver, 50 * DT, record=(), progress=False)
    args = prepared(scene, params, state, solver)
    assert args[0].dtype == jnp.float64 and args[6][2] is None      # no low-order part in float64
    assert_the_loop_equals_the_passes(args, params, scene, rel=1e-12, dtype=jnp.float64, sweeps=10)


@functools.lru_cache(maxsize=None)
def falling_pile_8ms():
    """The released pile 8 ms into its fall: a few contacts at work among thousands listed."""
    scene, params, state = released_pile()
    state = jg.simulate(scene, params, state, jg.Solver(dt=DT, sweeps=20), t_end=0.008, progress=False)[0]
    return scene, params, jg.init_contacts(scene, state, XLA)


def logged_updates(args, params, scene, sweeps):
    """The loop's updates of one step (``_loop.replay_at``'s log) counted by kind: walls, pairs,
    correction alone, waiting pairs' first visits; and the listed walls."""
    out = replayed(args, params, scene, sweeps)
    return np.bincount(out[9][:, 0], minlength=4), len(out[4])


def replayed(args, params, scene, sweeps):
    """``_loop.replay_at`` of one step from the operands ``prepared`` gives: the listing and the log."""
    _, _, _, w, warm, (v_free, omega), (partner, x, x_lo, v, warm_at) = args
    dtype = np.asarray(v_free).dtype
    inv_m, inv_i = _solver.inverse_masses(scene.mass, scene.radius, scene.q)
    consts = [0.0, 0.5 * DT, DT, 0.2, 0.0, np.inf, 1 / DT, 0.5, 1.0]        # ``_loop.N_CONSTS``, relax 0.2, tol 0
    ops = (v_free, omega, *warm_at, partner.astype(jnp.int32), x, jnp.zeros_like(x) if x_lo is None else x_lo, v,
           scene.radius, params.eps, params.beta0, w.valid, w.near, w.n, w.gap, w.inv_mn, w.inv_mt, w.target_n,
           w.target_t, w.impact, w.tau, w.un0, inv_m, inv_i, params.mu, params.mu_wall, consts,
           [_step.resting_speed(scene, XLA), 1 + 1 / scene.q])
    ops = [np.asarray(a) for a in ops]
    ops = [a.view(np.uint8) if a.dtype == np.bool_ else a if a.dtype.kind == "i" else a.astype(dtype) for a in ops]
    ops = [a[()] if a.ndim == 0 else a for a in ops]
    return _loop.replay_at(*ops, sweeps, True)


def test_slots_whose_update_cannot_change_anything_sleep_and_change_no_result():
    scene, params, state = falling_pile_8ms()
    args = prepared(scene, params, state, XLA)
    # the 20th sweep's updates: the first 19 sweeps are the same in either run
    last = logged_updates(args, params, scene, 20)[0] - logged_updates(args, params, scene, 19)[0]
    first, n_walls = logged_updates(args, params, scene, 1)
    assert n_walls > 50 and first[2] > 50
    # walls and correction candidates that changed nothing are not visited again
    assert last[0] < n_walls / 4 and last[2] < first[2] / 2
    assert_the_loop_equals_the_passes(args, params, scene)


def test_waiting_pairs_sleep_until_their_particles_changes_could_close_their_margins():
    scene, params, state = falling_pile_8ms()
    log_at = replayed(prepared(scene, params, state, XLA), params, scene, 20)[9]
    # pairs of the velocity solve that wait at the start (kind 3) and were visited later (kind 1);
    # woken by any change of their particles (the rule before), 8 of these 323 were
    waiting, visited = set(log_at[log_at[:, 0] == 3, 1]), set(log_at[log_at[:, 0] == 1, 1])
    assert len(waiting) > 200 and len(waiting & visited) <= len(waiting) // 100


def test_numba_kernel_equals_the_vectorised_passes_8_ms_into_the_fall():
    scene, params, state = falling_pile_8ms()
    assert_the_loop_equals_the_passes(prepared(scene, params, state, XLA), params, scene)


def test_numba_kernel_applies_the_warm_start_of_the_velocity_solves_pairs_as_the_vectorised_passes():
    scene, params, state = released_pile()
    # an impulse at every slot of the cache: those of pairs out of the velocity solve are not applied
    args = prepared(scene, params, warm_everywhere(state), XLA)
    assert not bool(jnp.all(args[2].valid | (args[2].partner >= state.x.shape[0])))
    assert float(jnp.max(jnp.abs(args[0] - args[5][0]))) > 0       # the warm start moves the velocities
    a, _ = assert_the_loop_equals_the_passes(args, params, scene)
    assert float(jnp.max(jnp.abs(a.shift))) > 0                     # impacts shifted to their time of impact


def test_numba_kernel_stops_at_the_same_sweep_with_tol():
    scene, params, state = released_pile()
    args = prepared(scene, params, state, XLA)
    a, b = assert_the_loop_equals_the_passes(args, params, scene, sweeps=100, tol=1e-4)
    assert 1 < int(a.sweeps) < 100 and int(b.sweeps) == int(a.sweeps)


def test_numba_kernel_under_vmap_gives_each_members_own_result():
    scene, params, state = released_pile()
    args = prepared(scene, params, state, XLA)
    mus = jnp.array([0.0, 0.3, 1.0], jnp.float32)
    # eps too: the loop computes the slots' targets from it
    run = lambda mu: by_the_loop(args, params.replace(mu=mu, eps=0.9 - 0.5 * mu), scene)
    batch = jax.vmap(run)(mus)
    # the batch ran through the handler of batched calls exactly when its members share threads
    assert ("jaxgran_gauss_seidel_threads_float32" in _native._HANDLERS) == _native.member_threads()
    for k, mu in enumerate(mus):
        for x, y in zip(jax.tree_util.tree_leaves(run(mu)), jax.tree_util.tree_leaves(batch), strict=True):
            np.testing.assert_array_equal(np.asarray(y)[k], np.asarray(x))


def test_numba_kernel_under_nested_vmap_gives_each_members_own_result():
    scene, params, state = released_pile()
    args = prepared(scene, params, state, XLA)
    mus, mu_walls = jnp.array([0.0, 1.0], jnp.float32), jnp.array([0.1, 0.5, 2.0], jnp.float32)
    one = lambda mu, mu_wall: by_the_loop(args, params.replace(mu=mu, mu_wall=mu_wall), scene).vel
    batch = jax.vmap(lambda mu: jax.vmap(lambda mw: one(mu, mw))(mu_walls))(mus)
    assert batch.shape == (2, 3) + args[0].shape
    for a, mu in enumerate(mus):
        for b, mw in enumerate(mu_walls):
            np.testing.assert_array_equal(np.asarray(batch[a, b]), np.asarray(one(mu, mw)))


def test_a_scene_without_walls_runs_through_the_numba_kernel():
    # two spheres colliding head on in free space: momentum is conserved exactly
    scene, params, _ = box_gas(2)
    scene = scene.replace(walls=jg.Walls())
    x = jnp.array([[0.0, 0.0], [1.5e-3, 0.0]], jnp.float32)
    v = jnp.array([[0.2, 0.0], [-0.2, 0.0]], jnp.float32)
    state = jg.State(x=x, v=v, omega=jnp.zeros(2, jnp.float32))
    solver = jg.Solver(dt=1e-5, sweeps=5, kernel="numba")
    params = params.replace(eps=0.5)
    final, _ = jg.simulate(scene, params, state, solver, 3e-3, record=(), progress=False)
    np.testing.assert_allclose(np.asarray(final.v), [[-0.1, 0.0], [0.1, 0.0]], atol=1e-6)


def test_each_step_of_a_short_fall_is_the_same_with_either_kernel():
    # the loop computes the pairs' slots itself (``_loop.solve_at``), to a few ulps of
    # XLA's: from the same state each step agrees to round-off.  (Whole runs part where
    # an impact's time of impact lies within the positions' round-off of the step's end:
    # one run takes it in this step, the other in the next.)
    scene, params, state = released_pile()
    steps = {kernel: jax.jit(functools.partial(_step.advance, scene, params, solver=jg.Solver(
        dt=DT, sweeps=10, kernel=kernel, compact=1.0), friction=True, record=())) for kernel in ("xla", "numba")}
    for _ in range(40):
        (a, _, _), (b, _, _) = steps["xla"](state=state), steps["numba"](state=state)
        np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=0, atol=1e-8)   # a few float32 ulps of 0.03 m
        np.testing.assert_allclose(np.asarray(b.v), np.asarray(a.v), rtol=0, atol=1e-5)
        state = a


def test_numba_kernel_default_on_cpu_and_not_with_accelerate():
    assert _native.kernel_for(jg.Solver()) == ("numba" if jax.default_backend() == "cpu" else "xla")
    assert _native.kernel_for(jg.Solver(accelerate=True)) == "xla"
    assert _native.kernel_for(jg.Solver(kernel="xla")) == "xla"


def test_numba_kernel_off_cpu_is_an_error_naming_the_backend(monkeypatch):
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="'gpu'"):
        _native.kernel_for(jg.Solver(kernel="numba"))
    assert _native.kernel_for(jg.Solver()) == "xla"


def test_an_unknown_kernel_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'fortran'"):
        jg.Solver(kernel="fortran")


def test_numba_kernel_with_accelerate_is_an_error():
    with pytest.raises(ValueError, match="accelerate"):
        jg.Solver(kernel="numba", accelerate=True)


@pytest.mark.slow
def test_batches_whose_members_share_numbas_threads_equal_their_single_runs():
    # the vmapped kernel and gradient tests again, in a process whose batches run their
    # members on numba's threads (the default job keeps them on one: tests/conftest.py)
    import subprocess
    import sys

    import numba
    env = {**os.environ, "JAXGRAN_MEMBER_THREADS": "1"}
    probe = subprocess.run([sys.executable, "-c", "from jaxgran import _native; print(_native.member_threads())"],
                           env=env, capture_output=True, text=True, check=True)
    if probe.stdout.strip() != "True":
        pytest.skip(f"numba has no thread-safe threading layer here (config {numba.config.THREADING_LAYER!r})")
    here = os.path.dirname(os.path.abspath(__file__))
    tests = [os.path.join(here, "test_kernel.py") + "::" + name for name in (
        "test_numba_kernel_under_vmap_gives_each_members_own_result",
        "test_numba_kernel_under_nested_vmap_gives_each_members_own_result")]
    tests.append(os.path.join(here, "test_adjoint.py") + "::test_the_gradient_of_a_vmapped_run_is_each_members_own")
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-m", "", *tests],
                         env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "3 passed" in run.stdout

"""Neighbour list, colouring and overflow: no contact is ever dropped silently."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import _build, _contacts
from jaxgran._contacts import allocate, build
from jaxgran.scenes import falling_pile

R, M = 5e-4, 1e-3
# one compiled program per capacity, as simulate builds it (op by op it is ~120 small ones)
build_jit = jax.jit(build, static_argnums=(2, 3, 4, 5, 6, 7))


def packing(n=300, seed=0):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    g = np.array([(i % side, i // side) for i in range(n)], float) * 2.05 * R
    return g + rng.uniform(-0.02 * R, 0.02 * R, g.shape), np.full(n, R) * rng.uniform(0.8, 1.0, n)


def pairs_of(cache, n):
    p = np.asarray(cache.partner)
    out = set()
    for c in range(p.shape[0]):
        for i in range(n):
            j = p[c, i]
            if j < n:
                assert p[c, j] == i               # both ends hold the pair in the same colour
                out.add((min(i, j), max(i, j)))
    return out


def test_candidates_are_exactly_the_pairs_within_reach():
    x, r = packing()
    cache = allocate(jnp.array(x), jnp.array(r), 0, jg.Solver())
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    cut = r[:, None] + r[None] + cache.skin
    brute = {(i, j) for i in range(len(x)) for j in range(i + 1, len(x)) if d[i, j] < cut[i, j]}
    assert pairs_of(cache, len(x)) == brute
    assert int(cache.overflow) == 0


def test_each_colour_is_a_matching():
    x, r = packing()
    cache = allocate(jnp.array(x), jnp.array(r), 0, jg.Solver())
    p = np.asarray(cache.partner)
    for c in range(p.shape[0]):
        members = p[c][p[c] < len(x)]
        assert len(set(members.tolist())) == len(members)   # no particle twice in a colour


def colours_used(partner, n):
    return int(np.sum(np.any(np.asarray(partner) < n, axis=1)))


def test_the_papers_pile_takes_as_few_colours_as_its_most_crowded_sphere():
    # a sphere with Delta candidates needs Delta colours (the lower bound); the hexagonal
    # pile reaches it (greedy rounds in a random order took 9 for Delta = 6)
    for seed in (0, 1):
        scene, _, state = falling_pile("b", seed=seed)
        cache = allocate(state.x, scene.radius, 2, jg.Solver(dt=2e-5), v=state.v)
        p, n = np.asarray(cache.partner), state.x.shape[0]
        delta = int(np.max(np.sum(p < n, axis=0)))
        assert delta == 6
        assert colours_used(p, n) == delta
        assert cache.max_colors == delta + 1                  # one spare


def test_the_host_pair_search_by_cells_finds_exactly_the_pairs_of_a_brute_force_search():
    # sizing runs on the host: polydisperse, clustered, with a far outlier and a coincident pair
    rng = np.random.default_rng(3)
    xs = np.concatenate([rng.uniform(0, 0.02, (300, 2)), rng.normal(0.03, 1e-3, (100, 2)), [[0.5, -0.2]]])
    xs[1] = xs[0]
    rs = rng.uniform(3e-4, 8e-4, len(xs))
    skin = 2e-4
    i, j, d = _contacts._near_pairs(xs, rs, skin)
    diff = xs[None, :, :] - xs[:, None, :]                        # x_j - x_i
    near = np.sum(diff * diff, -1) < (rs[:, None] + rs[None, :] + skin) ** 2
    np.fill_diagonal(near, False)
    assert len(i) == int(near.sum()) > len(xs)
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(*np.nonzero(near)))
    np.testing.assert_array_equal(d, xs[j] - xs[i])


def test_the_lattice_colouring_is_chosen_for_large_hexagonal_packings_only():
    skin = 0.4 * R
    hexagonal = falling_pile("b", relaxed=False)[2].x
    small = falling_pile("b", n=400, relaxed=False)[2].x
    square, r = packing(1200)
    choose = lambda x, solver=jg.Solver(): _contacts.choose_colouring(solver, np.asarray(x, float),
                                                                        np.full(len(x), R), skin)
    assert choose(hexagonal) == "lattice"
    assert choose(small) == "greedy" and choose(square) == "greedy"
    assert choose(small, jg.Solver(colouring="lattice")) == "lattice"
    assert choose(hexagonal, jg.Solver(colouring="greedy")) == "greedy"


def test_kempe_swaps_colour_a_bipartite_graph_with_delta_colours():
    # Koenig's theorem: a bipartite graph's edges take Delta colours, and the Kempe-chain
    # argument proving it is the one _kempe runs; the square packing is bipartite
    x, r = packing(400)
    n = len(x)
    nbr, _ = _contacts._candidates(jnp.array(x), jnp.array(r), 0.4 * float(r.max()), 8, 12)
    colour, _ = _contacts._color(nbr, jnp.zeros(nbr.shape, jnp.uint32), 24)   # greedy, no preference
    greedy = _contacts._partner_table(nbr, colour, _contacts.MAX_COLORS)
    delta = int(np.max(np.sum(np.asarray(nbr) < n, axis=1)))
    assert colours_used(greedy, n) > delta
    kempe = jax.jit(_contacts._kempe, static_argnums=2)(greedy, jnp.int32(delta), 4096)
    assert colours_used(kempe, n) == delta
    edges = lambda p: {(min(i, j), max(i, j)) for c, row in enumerate(np.asarray(p)) for i, j in enumerate(row) if j < n}
    assert edges(kempe) == edges(greedy)
    p = np.asarray(kempe)
    for c in range(p.shape[0]):
        m = p[c] < n
        assert np.all(p[c, p[c][m]] == np.arange(n)[m])       # both ends in the same colour: a matching


STRUCTURE_CASES = {"random packing, greedy": ("greedy", 12, 8), "random packing, lattice rounds": ("lattice", 12, 8),
                   "too few neighbour slots": ("greedy", 3, 8), "too few cell slots": ("greedy", 12, 1)}


@pytest.mark.parametrize("case", STRUCTURE_CASES)
def test_the_compiled_build_makes_the_vectorised_builds_table(case):
    # on a CPU backend _structure is the numba loop of _build; _structure_xla the same
    # algorithm in vectorised operations (any backend), here the reference
    colouring, k_nbr, k_cell = STRUCTURE_CASES[case]
    x, r = packing(400, seed=3)
    x, r = jnp.asarray(x, jnp.float32), jnp.asarray(r, jnp.float32)
    args = (r, 0.4 * R, k_nbr, k_cell, 12, 24, colouring)
    loop = jax.jit(lambda x: _contacts._structure(x, *args))(x)
    ref = jax.jit(lambda x: _contacts._structure_xla(x, *args))(x)
    np.testing.assert_array_equal(np.asarray(loop[0]), np.asarray(ref[0]))
    assert int(loop[1]) == int(ref[1])
    assert (int(loop[1]) != 0) == case.startswith("too few")


def test_the_compiled_build_colours_the_papers_pile_as_the_vectorised_one_also_under_vmap():
    scene, _, state = falling_pile("b")
    c = jg.init_contacts(scene, state, jg.Solver()).contacts
    assert c.colouring == "lattice"
    sheared = np.asarray(state.x) + np.outer(np.linspace(0, 1e-4, scene.n), [1.0, 0.0])   # another table
    xs = jnp.stack([state.x, jnp.asarray(sheared, state.x.dtype)])
    args = (scene.radius, c.skin, c.max_neighbors, c.max_per_cell, c.max_colors, c.color_rounds, c.colouring)
    loop = jax.jit(jax.vmap(lambda x: _contacts._structure(x, *args)))(xs)
    for b in range(2):
        ref = jax.jit(lambda x: _contacts._structure_xla(x, *args))(xs[b])
        np.testing.assert_array_equal(np.asarray(loop[0][b]), np.asarray(ref[0]))
        assert int(loop[1][b]) == int(ref[1]) == 0


def test_a_batched_build_skips_the_members_not_wanted_and_builds_the_others_as_alone():
    # a batched rebuild runs its build when any member needs one: the others' results are
    # dropped (``rebuild_if_needed``), so the compiled build does not make them
    scene, _, state = falling_pile("b")
    c = jg.init_contacts(scene, state, jg.Solver()).contacts
    args = (scene.radius, c.skin, c.max_neighbors, c.max_per_cell, c.max_colors, c.color_rounds, c.colouring)
    xs = jnp.stack([state.x, state.x])
    partner, bits = jax.jit(jax.vmap(lambda x, w: _contacts._structure(x, *args, wanted=w)))(xs, jnp.array([True, False]))
    alone = jax.jit(lambda x: _contacts._structure(x, *args))(state.x)
    np.testing.assert_array_equal(np.asarray(partner[0]), np.asarray(alone[0]))
    assert np.all(np.asarray(partner[1]) == scene.n) and int(bits[1]) == 0
    assert int(np.sum(np.asarray(alone[0]) < scene.n)) > 4000       # the wanted one is a real table


def test_too_small_buffers_raise_their_overflow_bits():
    x, r = packing()
    cache = build_jit(jnp.array(x), jnp.array(r), 0, 2e-4, 2, 1, 2, 8)
    bits = int(cache.overflow)
    assert bits & jg.OVERFLOW_CELL and bits & jg.OVERFLOW_NEIGHBORS and bits & jg.OVERFLOW_COLORS


@pytest.mark.slow   # twin: test_too_small_buffers_raise_their_overflow_bits; the compile-once tests of test_transforms regrow too
def test_simulate_regrows_overflowing_buffers_and_matches_a_roomy_run():
    x, r = packing(100)
    n = len(x)
    rng = np.random.default_rng(1)
    scene = jg.Scene(radius=jnp.array(r), mass=jnp.full(n, M), gravity=(0.0, 0.0))
    state = jg.State(jnp.array(x), jnp.array(rng.normal(0, 0.2, (n, 2))), jnp.zeros(n))
    params = jg.Params(eps=0.8, mu=0.3, beta0=0.1)
    tight = jg.Solver(dt=1e-5, sweeps=5, max_neighbors=3)
    roomy = jg.Solver(dt=1e-5, sweeps=5, max_neighbors=16, max_per_cell=8, max_colors=16)
    f1, rec1 = jg.simulate(scene, params, state, tight, 2e-3)
    f2, rec2 = jg.simulate(scene, params, state, roomy, 2e-3)
    assert rec1["info"]["regrowths"] >= 1 and rec2["info"]["regrowths"] == 0
    np.testing.assert_allclose(np.asarray(f1.x), np.asarray(f2.x), rtol=0, atol=1e-9)


def test_a_particle_outrunning_the_skin_is_flagged_by_step_and_sub_stepped_by_simulate():
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, M), gravity=(0.0, 0.0))
    state = jg.State(jnp.array([[0.0, 0.0], [0.05, 0.0]]), jnp.array([[100.0, 0.0], [0.0, 0.0]]), jnp.zeros(2))
    solver = jg.Solver(dt=1e-5, sweeps=2, skin=1e-4)
    cache = allocate(state.x, scene.radius, 0, solver)          # sized ignoring the speed
    _, info = jg.step(scene, jg.Params(eps=1.0), state.replace(contacts=cache), solver)
    assert int(info["overflow"]) & jg.OVERFLOW_SKIN
    fin, rec = jg.simulate(scene, jg.Params(eps=1.0), state.replace(contacts=cache), solver, 1e-3)
    # the fast sphere hit the resting one (elastic, equal masses: they swap velocities)
    np.testing.assert_allclose(np.asarray(fin.v), [[0.0, 0.0], [100.0, 0.0]], atol=1e-3)
    # simulate splits the step so that three sub-steps of 100 m/s fit in one radius
    assert rec["info"]["max_substeps"] == math.ceil(3 * 100.0 * 1e-5 / R - 1e-9)


def test_warm_start_carries_lasting_impulses_across_a_rebuild():
    x = np.array([[0.0, R], [0.0, 3 * R]])
    scene = jg.Scene(radius=jnp.full(2, R), mass=jnp.full(2, M), walls=jg.Walls(bottom=0.0))
    state = jg.init_contacts(scene, jg.State(jnp.array(x), jnp.zeros((2, 2)), jnp.zeros(2)), jg.Solver(dt=1e-5))
    solver = jg.Solver(dt=1e-5, sweeps=1)
    for _ in range(300):
        state, _ = jg.step(scene, jg.Params(eps=0.5), state, solver)
    old = state.contacts
    rebuilt = build_jit(state.x, scene.radius, 1, old.skin, old.max_neighbors, old.max_per_cell,
                    old.max_colors, old.color_rounds, old=old)
    weight = M * 9.81 * 1e-5                      # impulse of one sphere's weight over a step
    assert np.isclose(float(np.max(np.asarray(old.pn))), weight, rtol=1e-2)
    np.testing.assert_array_equal(np.sort(np.asarray(rebuilt.pn).ravel()), np.sort(np.asarray(old.pn).ravel()))


def test_a_pile_moving_as_a_block_keeps_its_neighbour_list():
    x, r = packing(100)
    n = len(x)
    scene = jg.Scene(radius=jnp.array(r), mass=jnp.full(n, M), gravity=(0.0, -9.81))
    solver = jg.Solver(dt=1e-5, sweeps=2)
    state = jg.init_contacts(scene, jg.State(jnp.array(x), jnp.zeros((n, 2)), jnp.zeros(n)), solver)
    skin = state.contacts.skin
    moved = state.replace(x=state.x + jnp.array([3.0 * skin, -5.0 * skin]))    # far beyond skin/2, rigidly
    _, info = jg.step(scene, jg.Params(eps=0.5), moved, solver)
    assert not bool(info["rebuilt"])
    one = moved.x.at[0].add(jnp.array([0.6 * skin, 0.0]))                    # one sphere alone: relative motion
    _, info = jg.step(scene, jg.Params(eps=0.5), moved.replace(x=one), solver)
    assert bool(info["rebuilt"])


def test_a_vmapped_rebuild_check_builds_only_inside_its_loop():
    # the build's argsort of cells, hoisted out of the while_loop (its input is
    # loop-invariant), would run for every member at every step of a vmapped run
    x, r = packing(100)
    n = len(x)
    scene = jg.Scene(radius=jnp.array(r), mass=jnp.full(n, M))
    one = jg.State(jnp.array(x), jnp.zeros((n, 2)), jnp.zeros(n))
    states = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), one)
    states = jg.init_contacts(scene, states, jg.Solver(dt=1e-5))
    check = jax.jit(jax.vmap(lambda s: _contacts.rebuild_if_needed(s.contacts, s.x, scene.radius, 0)))
    compiled = check.lower(states).compile()
    hlo = compiled.as_text()
    entry = hlo[hlo.index("\nENTRY"):]
    entry = entry[:entry.index("\n}")]
    assert " while(" in entry and " sort(" not in entry
    moved = states.replace(x=states.x.at[1, 0].add(jnp.array([0.6 * states.contacts.skin, 0.0])))
    _, rebuilt = compiled(moved)
    np.testing.assert_array_equal(np.asarray(rebuilt), [False, True])


def test_the_builds_sixfold_angle_is_cos_and_sin_of_six_times_the_direction():
    # the hexatic order's terms without trigonometric functions, in either build
    rng = np.random.default_rng(5)
    d = rng.normal(size=(1000, 2)) * rng.uniform(1e-6, 1e-2, size=(1000, 1))
    theta = np.arctan2(d[:, 1], d[:, 0])
    for c6, s6 in (_contacts._sextuple(jnp.asarray(d[:, 0]), jnp.asarray(d[:, 1])),
                   np.array([_build._sextuple(a, b) for a, b in d]).T):
        np.testing.assert_allclose(np.asarray(c6), np.cos(6 * theta), atol=1e-5)
        np.testing.assert_allclose(np.asarray(s6), np.sin(6 * theta), atol=1e-5)
    assert _build._sextuple(0.0, 0.0) == (1.0, 0.0)

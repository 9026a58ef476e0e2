"""The compiled loop's stages (``jaxgran._loop``) on consecutive steps of a run, each step
visited once in turn, as in the run, against one step called again and again.

    python benchmarks/bench_loop.py [--quick] [--steps 24] [--rounds 7]

It captures the operands of the loop's FFI call on ``--steps`` consecutive steps of the
paper's fall (10, 60 and 85 ms in) and of the settled pile, as the run passes them (a
``jax.debug.callback`` on ``_native._call``), and times the listing (``_listing_at``) and the
rest of the loop (``_solve_listed``: warm start, live lists, sweeps, end), called from
Python on the captured operands:

- *in turn*: step 1, 2, ..., n, 1, 2, ... -- the data change from call to call, as in a run;
- *repeated*: each step called ``--steps`` times before the next.

The two differ because the branch predictor learns a step it sees again and again: a
repeated step's timing is optimistic (session 24, docs/performance.md: the listing of the
fall ran 1.3-1.6x faster repeated), so measure the loop's variants in turn.  Best of
``--rounds`` interleaved rounds, in microseconds per call.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from harness import setup
from problems import paper_scene

import jaxgran as jg
from jaxgran import _loop, _native
from jaxgran.scenes import falling_pile


def captured(scene, params, state, solver, n):
    """The operands of the loop's calls on the ``n`` steps of a rollout from ``state``."""
    saved, call = [], _native._call

    def spy(out, *ops):
        jax.debug.callback(lambda *a: saved.append([np.asarray(x) for x in a]), *ops)
        return call(out, *ops)
    _native._call = spy
    try:
        jax.block_until_ready(jax.jit(lambda p, s: jg.rollout(scene, p, s, solver, n)[0].x)(params, state))
    finally:
        _native._call = call
    return saved


def stages(ops):
    """(listing(), solve()): the two stages of the loop on one step's operands (``_loop.at_operands``' order)."""
    o = [a.view(np.uint8) if a.dtype == np.bool_ else a for a in ops]
    sweeps, friction = int(o[29][0]), bool(o[29][1])
    impact, overlap = np.empty(o[6].shape, np.uint8), np.empty(1, o[0].dtype)

    def listing():
        return _loop._listing_at(o[6], o[2], o[3], o[7], o[8], o[9], o[1], o[10], o[11], o[12], o[13][()], o[14][()],
                                 o[18], o[28], o[30], friction, impact, overlap)
    fv, iv, fo, io, v_end, n_end, wj, wi, touched = listing()
    out = [np.empty(1, o[0].dtype), np.empty(1, np.int32), np.empty(1, np.int32)]

    def solve():
        vel, omg, wpn, wpt, fv_, fo_ = o[0].copy(), o[1].copy(), o[4].copy(), o[5].copy(), fv.copy(), fo.copy()
        zeros = [np.zeros_like(o[0]), np.zeros_like(o[0]), np.zeros_like(o[2]), np.zeros_like(o[2])]
        return _loop._solve_listed(vel, omg, zeros[0], zeros[1], zeros[2], zeros[3], wpn, wpt, fv_, iv, fo_, io, v_end,
                                   n_end, wj, wi, touched, o[17], o[19], o[20], o[21], o[22], o[23], o[24], o[25],
                                   o[26], o[27], o[10], o[11], o[12], o[15][()], o[16][()], o[28], sweeps, friction,
                                   *out, False)
    return listing, solve


def timed(fns, rounds):
    """(in turn, repeated): best µs per call of the functions ``fns``, over interleaved rounds."""
    best_turn = best_rep = np.inf
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(3):
            for f in fns:
                f()
        best_turn = min(best_turn, (time.perf_counter() - t) / (3 * len(fns)))
        t = time.perf_counter()
        for f in fns:
            for _ in range(3):
                f()
        best_rep = min(best_rep, (time.perf_counter() - t) / (3 * len(fns)))
    return best_turn * 1e6, best_rep * 1e6


def main():
    args = setup(__doc__.splitlines()[0], lambda ap: (ap.add_argument("--steps", type=int, default=24),
                                                      ap.add_argument("--rounds", type=int, default=7)))
    steps = 8 if args.quick else args.steps
    solver = jg.Solver(dt=2e-5, sweeps=20)
    scene, params, state = falling_pile("b")
    state = jg.init_contacts(scene, state, solver)
    cases = []
    for t in ((0.06,) if args.quick else (0.01, 0.06, 0.085)):
        state = jg.simulate(scene, params, state, solver, t_end=t, progress=False)[0]
        cases.append((f"the fall, {1e3 * t:.0f} ms in", captured(scene, params, state, solver, steps)))
    if not args.quick:
        s_scene, s_params, s_state = paper_scene(1562, v_rms=0.0, delta=0.0)
        s_solver = jg.Solver(dt=1e-5, sweeps=20)
        s_state = jg.rollout(s_scene, s_params, jg.init_contacts(s_scene, s_state, s_solver), s_solver, 20)[0]
        cases.append(("the settled pile", captured(s_scene, s_params, s_state, s_solver, steps)))
    print(f"\n{steps} consecutive steps, 20 sweeps, best of {args.rounds} rounds (µs per call)\n")
    print("| steps | candidate pairs | listing in turn | listing repeated | rest of the loop in turn | rest repeated |")
    print("|---|---|---|---|---|---|")
    for name, seq in cases:
        pairs = [stages(ops) for ops in seq]
        n_cand = np.mean([len(rows[0]) + len(rows[2]) for rows in (p[0]() for p in pairs)])
        lt, lr = timed([p[0] for p in pairs], args.rounds)
        st, sr = timed([p[1] for p in pairs], args.rounds)
        print(f"| {name} | {n_cand:.0f} | {lt:.0f} | {lr:.0f} | {st:.0f} | {sr:.0f} |")


if __name__ == "__main__":
    main()

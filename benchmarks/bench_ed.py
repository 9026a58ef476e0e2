"""Benchmark of the event-driven engine on the paper's falling pile.

Luding et al. 1996, simulation (b): N = 1562 spheres of d = 1 mm in a channel of
width L = 20.2 d, triangular lattice with lattice constant d (1 + 0.01), rows of
20 and 19, the bottom removed at t = 0; eps = eps_w = 0.9, mu = mu_w = 0.5,
beta0 = beta0_w = 0.2.  By default the bare lattice with random velocities (rms
0.05 m/s), so that rates compare across N and sessions; ``--relaxed`` starts from
the paper's relaxed pile (``falling_pile``'s default: shipped for N = 1562, made
once and cached for other N).  Prints collisions per second of wall time (numba compile
excluded) for N = 400, 1562, 6000 (same width, more or fewer rows), with the TC
model (tc = 1e-5 s, the default) and without (tc = 0, as in the paper).  Rates
per second of wall time and of this thread's CPU time (the same on an idle
machine; the CPU figure is the fair one on a busy one).

    python benchmarks/bench_ed.py [--t-end 0.1] [--n 400 1562 6000] [--tc 1e-5 0] [--relaxed]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax

import jaxgran.ed as ed
from jaxgran.scenes import falling_pile

D = 1e-3   # diameter, m


def pile(n, seed=0, relaxed=False):
    """(scene, params, state): the paper's pile of n spheres, preset (b), bottom removed, float64."""
    with jax.enable_x64(True):     # the scene builder's arrays follow JAX's precision
        return falling_pile("b", n=n, seed=seed, relaxed=relaxed)


def run(n, t_end, tc, relaxed=False):
    scene, params, state = pile(n, relaxed=relaxed)
    cpu = time.thread_time()
    _, rec = ed.simulate(scene, params, state, t_end, tc=tc, record=())
    rec["cpu_time_s"] = time.thread_time() - cpu   # this thread's CPU time: robust to a busy machine
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t-end", type=float, default=0.1)
    ap.add_argument("--n", type=int, nargs="+", default=[400, 1562, 6000])
    ap.add_argument("--tc", type=float, nargs="+", default=[1e-5, 0.0],
                    help="TC model contact durations, s (0: off, as in the paper)")
    ap.add_argument("--relaxed", action="store_true", help="start from the paper's relaxed pile")
    args = ap.parse_args()

    start = time.perf_counter()
    run(40, 1e-3, 1e-5)                    # compile (or load numba's cache)
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - start:.1f} s")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus (one used), numba, float64; "
          f"preset (b), t_end = {args.t_end:g} s, {'relaxed pile' if args.relaxed else 'bare lattice'}")
    print(f"{'tc/s':>6} {'N':>6} {'collisions':>11} {'pair':>10} {'wall':>9} {'crossings':>10} {'stale':>9} "
          f"{'TC':>9} {'smooth':>8} {'events':>11} {'wall s':>8} {'cpu s':>8} {'coll/s':>9} {'coll/cpu-s':>10} "
          f"{'ev/cpu-s':>9} {'overlap/d':>9}")
    for tc in args.tc:
        for n in args.n:
            try:
                rec = run(n, args.t_end, tc, args.relaxed)
            except ed.InelasticCollapseError as err:
                print(f"{tc:>6.0e} {n:>6} {str(err)}", flush=True)
                continue
            coll = rec["n_collisions"] + rec["n_wall_collisions"]
            print(f"{tc:>6.0e} {n:>6} {coll:>11} {rec['n_collisions']:>10} {rec['n_wall_collisions']:>9} "
                  f"{rec['n_cell_crossings']:>10} {rec['n_stale_events']:>9} {rec['n_tc_collisions']:>9} "
                  f"{rec['n_tc_smooth_collisions']:>8} {rec['n_events']:>11} {rec['wall_time_s']:>8.2f} {rec['cpu_time_s']:>8.2f} "
                  f"{rec['collisions_per_second']:>9.3g} {coll / rec['cpu_time_s']:>10.3g} "
                  f"{rec['n_events'] / rec['cpu_time_s']:>9.3g} {rec['max_overlap'] / D:>9.1e}", flush=True)


if __name__ == "__main__":
    main()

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

    python benchmarks/bench_ed.py [--quick] [--t-end 0.1] [--n 400 1562 6000] [--tc 1e-5 0] [--relaxed]
"""

from __future__ import annotations

import time

import jax

import jaxgran.ed as ed
from jaxgran.scenes import falling_pile

from harness import setup
from problems import D


def pile(n, seed=0, relaxed=False):
    """(scene, params, state): the paper's pile of n spheres, preset (b), bottom removed, float64."""
    with jax.enable_x64(True):     # the scene builder's arrays follow JAX's precision
        return falling_pile("b", n=n, seed=seed, relaxed=relaxed)


def run(n, t_end, tc, relaxed=False):
    scene, params, state = pile(n, relaxed=relaxed)
    cpu = time.thread_time()
    _, rec = ed.simulate(scene, params, state, t_end, tc=tc, record=())
    info = dict(rec["info"], cpu_time_s=time.thread_time() - cpu)   # this thread's CPU time: robust to a busy machine
    return info


def main():
    def extra(ap):
        ap.add_argument("--t-end", type=float, default=None, help="s (default 0.1; --quick: 0.02)")
        ap.add_argument("--n", type=int, nargs="+", default=None, help="default 400 1562 6000 (--quick: 400)")
        ap.add_argument("--tc", type=float, nargs="+", default=[1e-5, 0.0],
                        help="TC model contact durations, s (0: off, as in the paper)")
        ap.add_argument("--relaxed", action="store_true", help="start from the paper's relaxed pile")
    args = setup(__doc__, extra, x64=False, precision="float64", engine="numba")
    args.n = args.n or ([400] if args.quick else [400, 1562, 6000])
    args.t_end = args.t_end or (0.02 if args.quick else 0.1)

    start = time.perf_counter()
    run(40, 1e-3, 1e-5)                    # compile (or load numba's cache)
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - start:.1f} s")
    print(f"one core used; preset (b), t_end = {args.t_end:g} s, {'relaxed pile' if args.relaxed else 'bare lattice'}")
    print(f"{'tc/s':>6} {'N':>6} {'collisions':>11} {'pair':>10} {'wall':>9} {'crossings':>10} {'stale':>9} "
          f"{'TC':>9} {'smooth':>8} {'events':>11} {'wall s':>8} {'cpu s':>8} {'coll/s':>9} {'coll/cpu-s':>10} "
          f"{'ev/cpu-s':>9} {'overlap/d':>9}")
    for tc in args.tc:
        for n in args.n:
            try:
                info = run(n, args.t_end, tc, args.relaxed)
            except ed.InelasticCollapseError as err:
                print(f"{tc:>6.0e} {n:>6} {str(err)}", flush=True)
                continue
            coll = info["n_collisions"] + info["n_wall_collisions"]
            print(f"{tc:>6.0e} {n:>6} {coll:>11} {info['n_collisions']:>10} {info['n_wall_collisions']:>9} "
                  f"{info['n_cell_crossings']:>10} {info['n_stale_events']:>9} {info['n_tc_collisions']:>9} "
                  f"{info['n_tc_smooth_collisions']:>8} {info['n_events']:>11} {info['wall_time_s']:>8.2f} {info['cpu_time_s']:>8.2f} "
                  f"{info['collisions_per_second']:>9.3g} {coll / info['cpu_time_s']:>10.3g} "
                  f"{info['n_events'] / info['cpu_time_s']:>9.3g} {info['max_overlap'] / D:>9.1e}", flush=True)


if __name__ == "__main__":
    main()

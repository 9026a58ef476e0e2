"""What record "contacts" costs the CD engine: ``jaxgran.simulate`` of the paper's pile
(falling, bottom removed) with and without it, the same steps and chunks.

    python benchmarks/bench_contacts_record.py [--quick] [--x64] [--n 1562] [--steps 500]
"""

from __future__ import annotations

import time

import jaxgran as jg
from jaxgran import scenes

from harness import setup


def main():
    args = setup(__doc__.splitlines()[0], lambda ap: (ap.add_argument("--n", type=int, default=1562),
                                                      ap.add_argument("--steps", type=int, default=500)))
    n = 400 if args.quick and args.n == 1562 else args.n
    scene, params, state = scenes.falling_pile("b", n=n)
    solver = jg.Solver(dt=1e-5, sweeps=20)
    t_end = args.steps * solver.dt
    kinds = {"states": ("states",), "states+contacts": ("states", "contacts")}
    best, best_cpu, first, rows = {}, {}, {}, {}
    for rnd in range(4):      # interleaved rounds: load changes on a shared machine hit both alike
        for name, record in kinds.items():
            t0, c0 = time.perf_counter(), time.process_time()
            _, rec = jg.simulate(scene, params, state, solver, t_end, record=record, every=1e-3,
                                 progress=False, chunk_steps=args.steps)
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            if rnd == 0:
                first[name] = dt
            else:
                best[name] = min(best.get(name, dt), dt)
                best_cpu[name] = min(best_cpu.get(name, cpu), cpu)
            rows[name] = len(rec.get("contact_i", ()))
    print(f"N = {n}, {args.steps} steps of {solver.dt} s, every 1e-3 s")
    for name in kinds:
        print(f"  {name:16s} first call (compiles) {first[name]:6.2f} s   best {best[name]:6.2f} s   "
              f"(CPU {best_cpu[name]:6.2f} s)   contact rows {rows[name]}")
    for what, b in (("wall", best), ("CPU", best_cpu)):
        print(f"  contacts cost: {100 * (b['states+contacts'] / b['states'] - 1):+.0f} % {what} time")


if __name__ == "__main__":
    main()

"""Tall piles: what it costs to carry a column's weight, plain against accelerated sweeps.

    python benchmarks/bench_tall.py [--quick] [--x64]

A ``jaxgran.scenes.zigzag_column`` of H spheres (frictionless walls, so the floor must carry
the whole weight) starts at rest, touching, and runs for T = 30 ms at dt = 1e-5 s.  Plain
Gauss-Seidel spreads the weight like diffusion, in O(H^2) sweeps; the accelerated sweeps
(``Solver(accelerate=True)``, Nesterov-extrapolated) in O(H).  For each H, sweep count and
variant it prints the floor force over the weight in the last 10 ms (its error is the
distance from 1), the largest overlap, the wall time per simulated second (compile
excluded: the run is timed after a first, compiling call of the same run) and the compile
time (the first call's time less the second's).
"""

from __future__ import annotations

import jaxgran as jg
from jaxgran import observables as ob
from jaxgran.scenes import zigzag_column

from harness import first_and_best, setup
from problems import D

T, EVERY = 0.03, 0.01


def run(h, sweeps, accelerate):
    """(floor force / weight in the last interval, max overlap / d, s per simulated s, compile s)."""
    scene, params, state = zigzag_column(h, mu_wall=0.0)
    solver = jg.Solver(dt=1e-5, sweeps=sweeps, accelerate=accelerate)
    sim = lambda: jg.simulate(scene, params, state, solver, T, record=("wall_impulse",), every=EVERY)[1]
    first, wall, rec = first_and_best(sim)
    force = float(ob.floor_load(rec, scene)[-1])
    return force, float(rec["info"]["max_overlap"]) / D, wall / T, first - wall


def main():
    args = setup(__doc__.splitlines()[0])
    heights = (100, 300) if args.quick else (100, 300, 1000)
    sweep_counts = (12, 20) if args.quick else (12, 20, 60)
    print(f"\n{'H':>5} {'sweeps':>6} {'variant':>11} {'floor/weight':>12} {'overlap/d':>10} {'s per sim s':>11} "
          f"{'compile s':>9}")
    for h in heights:
        for sweeps in sweep_counts:
            for accelerate in (False, True):
                force, overlap, cost, compile_s = run(h, sweeps, accelerate)
                name = "accelerated" if accelerate else "plain"
                print(f"{h:>5} {sweeps:>6} {name:>11} {force:>12.3f} {overlap:>10.2e} {cost:>11.0f} "
                      f"{compile_s:>9.1f}", flush=True)


if __name__ == "__main__":
    main()

"""Simulate only the effects a scene calls for: time and program size of a rollout on the
paper's scene with one effect removed at a time (friction, walls, gravity, observables).

    python benchmarks/bench_effects.py [--quick] [--x64] [--n 1562]
"""

from __future__ import annotations

import re

import jaxgran as jg

from harness import best_times, compiled, setup
from problems import paper_scene

ALL = ("impacts", "impulse", "states", "wall_impulse")


def count_ops(text):
    """Operations in a StableHLO module (lowered) or an HLO module (compiled)."""
    return len(re.findall(r"^\s*(?:ROOT )?%\S+ = |^\s*(?:stablehlo|func)\.\w+", text, re.M))


def main():
    args = setup(__doc__.splitlines()[0], lambda ap: ap.add_argument("--n", type=int, default=1562))
    n = 400 if args.quick and args.n == 1562 else args.n
    n_steps, every = 10, 5
    solver = jg.Solver(dt=1e-5, sweeps=20)
    scene, params, state = paper_scene(n)
    frictionless = params.replace(mu=0.0, mu_wall=0.0)
    variants = [   # (name, scene, params, record, solver.friction): one effect removed at a time
        ("full: friction, walls, gravity, all records", scene, params, ALL, None),
        ("frictionless, friction inferred (mu = 0)", scene, frictionless, ALL, None),
        ("frictionless, friction=None inside jit", scene, frictionless, ALL, "traced"),
        ("no walls", scene.replace(walls=jg.Walls()), params, ALL, None),
        ("zero gravity", scene.replace(gravity=(0.0, 0.0)), params, ALL, None),
        ("no observables (record=())", scene, params, (), None),
    ]
    if args.quick:
        variants = variants[:2] + variants[3:4]
    print(f"rollout of {n_steps} steps (record every {every}), N = {n}, dt = {solver.dt:g} s, "
          f"sweeps = {solver.sweeps}, preset (b); friction resolved from the concrete Params outside jit,"
          f" except where noted (jaxgran.simulate's way: always on)")
    runs = []
    for name, sc, p, rec, fr in variants:
        sv = solver if fr == "traced" else solver.replace(friction=jg.friction_on(solver, p))
        st = jg.init_contacts(sc, state, sv)
        f = (lambda sv_, rec_: lambda sc_, p_, st_: jg.rollout(
            sc_, p_, st_, sv_, n_steps, record=rec_, every=every, checkpoint=False))(sv, rec)
        exe, t_comp, lowered = compiled(f, sc, p, st)
        runs.append((name, sv, exe, (sc, p, st), t_comp, lowered.as_text()))
    # many short interleaved samples: on a shared machine the best of many is the one least disturbed
    wall = [t / n_steps for t in best_times([(r[2], r[3]) for r in runs], rounds=5 if args.quick else 15,
                                            repeats=2)]
    print(f"{'variant':44s} {'friction':>8} {'ms/step':>8} {'ratio':>6} {'lowered':>8} {'compiled':>8} "
          f"{'lines':>6} {'compile s':>9}")
    for (name, sv, exe, a, t_comp, text), t in zip(runs, wall):
        print(f"{name:44s} {str(sv.friction if sv.friction is not None else True):>8} {1e3 * t:8.3f} "
              f"{t / wall[0]:6.2f} {count_ops(text):8d} {count_ops(exe.as_text()):8d} {text.count(chr(10)):6d} "
              f"{t_comp:9.2f}")
    print("ratio: to the full scene's time; the third row compiles the same program as the first, so its\n"
          "ratio shows the timing noise.  lowered/compiled: operations in the StableHLO text / in the "
          "optimised HLO;\nlines: lines of the StableHLO text")


if __name__ == "__main__":
    main()

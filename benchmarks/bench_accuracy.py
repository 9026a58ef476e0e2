"""What accuracy costs in time: error against a known answer vs wall time per simulated
second, over time step dt, Gauss-Seidel sweeps and the early-exit tolerance tol.

    python benchmarks/bench_accuracy.py [--quick] [--x64] [--problem abc] [--all]

(a) static hexagonal column on a floor between walls (mu = 0.5, eps = 0.5, smooth walls): error =
    |floor force averaged over the second half of the run - weight| / weight;
(b) one ball dropped on the floor (eps_wall = 0.5): error = |apex ratio / eps^2 - 1|
    (apex after the bounce from the final state, in free flight: y + v_y^2 / 2g);
(c) dense pile, elastic and frictionless, in a closed box under gravity: error =
    |E(T) - E(0)| / E_kin(0), E = kinetic + potential energy.
Runs scan ``jaxgran._stepping._step`` (the step ``jaxgran.rollout`` scans): rollout's
info does not report the sweeps done, which tol > 0 needs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxgran as jg
from jaxgran import observables as ob
from jaxgran._stepping import _step
from jaxgran.scenes import bouncing_ball

from harness import best_time, compiled, setup
from problems import D, column, paper_scene

G = 9.81
H0 = 10 * D            # drop height of (b), gap to the floor


def column_problem(quick):
    scene, state = column(10, 10 if quick else 16)
    # frictionless walls: with wall friction the weight's split between floor and side walls
    # is statically indeterminate, so the floor force has no known answer
    return scene, state, jg.Params(eps=0.5, mu=0.5, beta0=0.2, mu_wall=0.0), ("wall_impulse",)


def ball(quick):
    scene, params, state = bouncing_ball(H0, eps=0.5, mu=0.5, beta0=0.2)
    return scene, state, params, ()


def pile(quick):
    scene, params, state = paper_scene(200, eps=1.0, eps_wall=1.0, mu=0.0, mu_wall=0.0, beta0=-1.0,
                                       beta0_wall=-1.0)
    top = float(jnp.max(state.x[:, 1])) + 2.5 * D
    return scene.replace(walls=scene.walls.replace(top=top)), state, params, ()


def energy(scene, st):
    """(kinetic incl. rotation, total) energy of one state, J (``observables.energies``)."""
    one = {"t": np.zeros(1), **{k: np.asarray(getattr(st, k))[None] for k in ("x", "v", "omega")}}
    e = ob.energies(one, scene)
    return float(e["kinetic"][0] + e["rotational"][0]), float(e["total"][0])


def error(key, scene, params, state, final, wall_imp, T):
    if key == "a":
        half = wall_imp.shape[0] // 2
        force = -np.sum(np.asarray(wall_imp, float)[half:, 2, 1]) / (T - T * half / wall_imp.shape[0])
        weight = float(np.sum(scene.mass)) * G
        return abs(force - weight) / weight
    if key == "b":
        # T = 60 ms lies between the first impact (45 ms) and the second (90 ms)
        y, vy = float(final.x[0, 1]) - D / 2, float(final.v[0, 1])
        return abs((y + vy ** 2 / (2 * G)) / H0 / float(params.eps_wall) ** 2 - 1)
    k0, e0 = energy(scene, state)
    return abs(energy(scene, final)[1] - e0) / k0


PROBLEMS = {"a": ("static column", column_problem, 0.004, 0.002),     # name, scene, T, T with --quick
            "b": ("bouncing ball", ball, 0.06, 0.06),
            "c": ("elastic frictionless pile", pile, 0.004, 0.002)}


def grid(key, mode):
    """(dt, sweeps, tol) rows, one axis at a time around dt = 1e-5 s, 10 sweeps.  Each row is a
    separate compile (~8 s on 2 shared CPU cores), so the default keeps 9 rows; --all has every
    value of dt (1e-4, 3e-5, 1e-5, 3e-6), sweeps (1, 3, 10, 30) and tol (0, 1e-4, 1e-6) (22 rows)."""
    dts = {"quick": (1e-4,), "default": (1e-4, 1e-5, 3e-6), "all": (1e-4, 3e-5, 1e-5, 3e-6)}[mode]
    sweeps = {"quick": (), "default": (1, 30), "all": (1, 3, 30)}[mode]
    tols = {"quick": (1e-4,), "default": (1e-4,), "all": (1e-4, 1e-6)}[mode]
    if key == "b":                      # one contact: one sweep is the exact solve
        return [(dt, 1, 0.0) for dt in (dts if mode == "all" else dts[:1])]
    rows = [(dt, 10, 0.0) for dt in dts]
    if key == "c" and mode != "all":
        return rows[:2]
    return rows + [(1e-5, s, 0.0) for s in sweeps] + [(1e-5, 100, tol) for tol in tols]


def run_fn(solver, friction, record, n_steps):
    def run(scene, params, state):
        def body(st, _):
            st, info, obs = _step(scene, params, st, solver, friction, record)
            return st, (obs.get("wall_impulse", 0.0), info["sweeps"], info["max_overlap"], info["overflow"])
        return jax.lax.scan(body, state, None, length=n_steps)
    return run


def main():
    def extra(ap):
        ap.add_argument("--problem", default="abc", help="any of a, b, c")
        ap.add_argument("--all", action="store_true", help="every dt, sweeps and tol value (minutes)")
    args = setup(__doc__.splitlines()[0], extra)
    mode = "quick" if args.quick else "all" if args.all else "default"
    for key in args.problem:
        title, make, T_full, T_quick = PROBLEMS[key]
        T = T_quick if args.quick else T_full
        scene, state, params, record = make(args.quick)
        print(f"\n({key}) {title}: N = {scene.n}, walls {scene.walls.present()}, eps = {params.eps}, "
              f"mu = {params.mu}, T = {T} s")
        print(f"{'dt':>7} {'sweeps':>6} {'tol':>6} {'error':>9} {'overlap/d':>9} {'s per sim s':>11} "
              f"{'mean sweeps':>11} {'compile s':>9}")
        for dt, sweeps, tol in grid(key, mode):
            solver = jg.Solver(dt=dt, sweeps=sweeps, tol=tol)
            st0 = jg.init_contacts(scene, state, solver)
            n_steps = round(T / dt)
            run = run_fn(solver, jg.friction_on(solver, params), record, n_steps)
            exe, t_comp, _ = compiled(run, scene, params, st0)
            t_run = best_time(exe, scene, params, st0, repeats=1, min_time=0.3)
            final, (wimp, nsw, ovl, bits) = exe(scene, params, st0)
            flag = "" if not int(np.bitwise_or.reduce(np.asarray(bits))) else "  OVERFLOW"
            err = error(key, scene, params, state, final, wimp, T)
            print(f"{dt:7.0e} {sweeps:6d} {tol:6.0e} {err:9.2e} {float(jnp.max(ovl)) / D:9.2e} "
                  f"{t_run / T:11.2f} {float(jnp.mean(nsw)):11.1f} {t_comp:9.2f}{flag}")


if __name__ == "__main__":
    main()

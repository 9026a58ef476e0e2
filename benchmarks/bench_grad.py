"""Gradients of a CD run: their time against the forward run (reverse mode, and forward
mode for one parameter), the API's overhead against a hand-written ``jax.grad(rollout)``,
and their memory -- one process.

    python benchmarks/bench_grad.py [--quick] [--x64] [--n 400] [--steps 1000]

1. the paper's pile (``falling_pile("b", n=N)``, the relaxed pile released), dt 2e-5 s,
   20 sweeps; the loss is the centre of mass's height at the end of the run
   (``jaxgran.losses.com_height``), differentiated with respect to mu_wall:
   * the forward run of the same compiled program (``jaxgran.sensitivity``'s value only);
   * ``jaxgran.sensitivity`` in reverse mode (goal <= 4x the forward run; the CD-cost
     issue owns the step, this figure the whole gradient), and in forward mode;
   * a hand-written ``jax.grad`` of ``jnp.mean(rollout(...)[0].x[:, 1])`` with the
     rollout's own per-interval checkpoints (goal: sensitivity <= 1.2x this);
   both gradients are printed, and must agree (same program, same realisation).
2. compiled temporary memory (XLA's ``memory_analysis``, the buffers the program
   allocates besides its inputs and outputs) of the reverse program for 10^2, 10^3,
   10^4 steps, against the same gradient without rematerialisation
   (``checkpoint=False``), which stores every step: goal sub-linear (10^4 steps well
   under 100x 10^2 steps).  Compiled, not run: the 10^4-step programs are not executed.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxgran as jg  # noqa: E402
from jaxgran import _sensitivity  # noqa: E402
from jaxgran.losses import com_height  # noqa: E402
from jaxgran.scenes import falling_pile  # noqa: E402

from harness import best_times, setup  # noqa: E402


def problem(scene, params, state, solver, n_steps, checkpoint=True, mode="reverse"):
    t_end = float(state.t) + n_steps * solver.dt
    loss = com_height(scene, [t_end])
    return _sensitivity.prepare(loss, scene, params, state, solver, t_end, wrt=("mu_wall",), checkpoint=checkpoint,
                                mode=mode)


def programs(prob):
    """(value program, derivative program in ``prob``'s mode) of a ``Problem``, each a
    function of no arguments."""
    args = (prob.plan, prob.theta, prob.scene, prob.params, prob.state)
    deriv = _sensitivity._reverse if prob.mode == "reverse" else _sensitivity._forward
    return (lambda: _sensitivity._value(*args)), (lambda: deriv(*args))


def temporaries(prob) -> float:
    """MiB of compiled temporaries of the reverse program of ``prob``."""
    exe = _sensitivity._reverse.lower(prob.plan, prob.theta, prob.scene, prob.params, prob.state).compile()
    return getattr(exe.memory_analysis(), "temp_size_in_bytes", float("nan")) / 2**20


def main():
    args = setup(__doc__, lambda ap: (ap.add_argument("--n", type=int, default=400, help="spheres in the pile"),
                                      ap.add_argument("--steps", type=int, default=None, help="steps timed"),
                                      ap.add_argument("--sweeps", type=int, default=20,
                                                      help="Gauss-Seidel sweeps per step (default 20; the "
                                                           "'paper' preset: 5)"),
                                      ap.add_argument("--no-memory", action="store_true",
                                                      help="skip the memory table (compiles 10^4-step programs)")))
    n_steps = args.steps or (200 if args.quick else 1000)
    scene, params, state = falling_pile("b", n=args.n)
    solver = jg.Solver(dt=2e-5, sweeps=args.sweeps)
    state = jg.init_contacts(scene, state, solver)

    print(f"\n1. time: N = {scene.n}, {n_steps} steps of {solver.dt:g} s, {solver.sweeps} sweeps, d(com height)/d mu_wall")
    prob = problem(scene, params, state, solver, n_steps)
    value, reverse = programs(prob)
    p0 = prob.params
    every = prob.plan.seg * prob.plan.m

    @jax.jit
    def hand(mu_wall):
        fin, _, _ = jg.rollout(scene, p0.replace(mu_wall=mu_wall), prob.state, prob.plan.solver, n_steps, every=every)
        return jnp.mean(fin.x[:, 1])

    hand_grad = jax.jit(jax.grad(hand))
    _, forward = programs(problem(scene, params, state, solver, n_steps, mode="forward"))
    mu = p0.mu_wall
    for f, a in ((value, ()), (reverse, ()), (hand, (mu,)), (hand_grad, (mu,)), (forward, ())):
        jax.block_until_ready(f(*a))             # compile and warm
    t_val, t_rev, t_hand, t_hand_grad, t_fwd = best_times(
        [(value, ()), (reverse, ()), (hand, (mu,)), (hand_grad, (mu,)), (forward, ())], rounds=2 if args.quick else 3)
    g_api = float(reverse()[1]["mu_wall"])
    g_fwd = float(forward()[1]["mu_wall"])
    g_hand = float(hand_grad(mu))
    print(f"  forward (sensitivity's value program): {t_val:.2f} s;  hand-written forward: {t_hand:.2f} s")
    print(f"  sensitivity, reverse: {t_rev:.2f} s = {t_rev / t_val:.2f}x the forward run (goal <= 4x)")
    print(f"  sensitivity, forward mode (one parameter, its tangent sweeps): {t_fwd:.2f} s = "
          f"{t_fwd / t_val:.2f}x the forward run; its derivative {g_fwd:.6e} m")
    print(f"  hand-written jax.grad(rollout): {t_hand_grad:.2f} s = {t_hand_grad / t_hand:.2f}x its forward run")
    print(f"  sensitivity / hand-written gradient: {t_rev / t_hand_grad:.2f}x (goal <= 1.2x)")
    print(f"  d(com height)/d mu_wall: sensitivity {g_api:.6e} m, hand-written {g_hand:.6e} m "
          f"(relative difference {abs(g_api - g_hand) / max(abs(g_hand), 1e-30):.1e})")

    if args.no_memory:
        return
    print("\n2. memory of the reverse program (compiled temporaries)")
    sizes = (100, 1000) if args.quick else (100, 1000, 10000)
    rows = []
    for n in sizes:
        remat = temporaries(problem(scene, params, state, solver, n))
        full = temporaries(problem(scene, params, state, solver, n, checkpoint=False))
        rows.append((n, remat, full))
        print(f"  {n:>6} steps: {remat:8.1f} MiB rematerialised (nested checkpoints), {full:8.1f} MiB without", flush=True)
    (n0, r0, f0), (n1, r1, f1) = rows[0], rows[-1]
    print(f"  {n1 // n0}x the steps: {r1 / r0:.1f}x the memory with checkpoints, {f1 / f0:.1f}x without "
          f"(sub-linear: below {n1 // n0}x)")


if __name__ == "__main__":
    main()

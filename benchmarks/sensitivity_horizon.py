"""How far ahead a gradient of the falling pile means something, and a fit against the ED engine.

Part 1 (horizon): on a reduced paper pile (``falling_pile("b", n)``, the bottom removed at
t = 0, one relaxed initial state per seed) the derivatives d L/d mu_wall of three losses
-- the centre of mass's height z(t), its vertical velocity v_z(t) and the vertical
impulse of both side walls over [0, t] -- are computed for every output time t at once by
forward mode (``jax.jvp`` of ``jaxgran.rollout``, vmapped over the seeds: the same
derivative ``jaxgran.sensitivity`` returns, for all horizons in one pass; one horizon of
seed 0 is cross-checked with ``jaxgran.sensitivity`` in reverse mode).  Printed per horizon: the
seeds' mean gradient, their spread (std), and the slope of the seed-averaged loss by
central differences (mu_wall +- 0.1), the sensitivity an experiment would measure.  The
figure goes to ``--out`` (default docs/sensitivity/).

Part 2 (fit): an "experiment" made by the ED engine (``jaxgran.ed.simulate``, same
initial state, mu_wall = 0.8, eps = eps_wall = 0.9), fitted by ``jaxgran.fit`` on the CD
engine from mu_wall = 0.3, eps = 0.97 with a loss of the centre of mass's height and
velocity; the same fit against a CD-made experiment is the control.

    python benchmarks/sensitivity_horizon.py            # n = 120, 4 seeds, 20 ms, fits of 12 ms, 15 steps
    python benchmarks/sensitivity_horizon.py --quick    # n = 40, 3 seeds, 6 ms, fits of 4 steps
"""

from __future__ import annotations

import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax
import jax.numpy as jnp
import numpy as np

import harness


def options(ap):
    ap.add_argument("--n", type=int, default=None, help="spheres (default 120; --quick 40)")
    ap.add_argument("--seeds", type=int, default=None, help="initial states (default 4; --quick 3)")
    ap.add_argument("--t-end", type=float, default=None, help="horizon, s (default 0.02; --quick 0.006)")
    ap.add_argument("--fit-t", type=float, default=None, help="fit window, s (default 0.012; --quick 0.003)")
    ap.add_argument("--fit-steps", type=int, default=None, help="optimizer steps (default 15; --quick 4)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "sensitivity"))
    ap.add_argument("--replot", action="store_true", help="only redraw the figure from --out/horizon.json")


def useful_horizon(times, mean, std, fd, n_seeds):
    """The last horizon (s) up to which the seed-mean gradient agrees with the FD of the seed
    mean within two standard errors (std / sqrt(seeds)) plus 10 % of the response, from the
    first horizon with a response above 5 % of the largest (before it, nothing to measure)."""
    mean, std, fd = (np.asarray(a, float) for a in (mean, std, fd))
    start = int(np.argmax(np.abs(fd) > 0.05 * np.abs(fd).max()))
    ok = np.abs(mean - fd) <= 2 * std / np.sqrt(n_seeds) + 0.1 * np.abs(fd)
    last = start
    while last < len(ok) and ok[last]:
        last += 1
    return float(times[last - 1]) if last > start else 0.0


def main():
    args = harness.setup(__doc__.split("\n")[0], options)
    if args.replot:
        with open(os.path.join(args.out, "horizon.json")) as f:
            saved = json.load(f)
        units = {"z": "m", "v_z": "m/s", "wall": "kg m/s"}
        useful = {k: useful_horizon(np.asarray(c["t_ms"]) / 1e3, c["mean_grad"], c["std_grad"], c["fd_of_mean"],
                                    saved["seeds"]) for k, c in saved["curves"].items()}
        print("useful horizons (ms):", {k: v * 1e3 for k, v in useful.items()})
        _figure(saved["curves"], useful, units, saved["n"], saved["seeds"], os.path.join(args.out, "horizon.png"))
        return
    quick = args.quick
    n = args.n or (40 if quick else 120)
    n_seeds = args.seeds or (3 if quick else 4)
    t_end = args.t_end or (0.006 if quick else 0.02)
    fit_t = args.fit_t or (0.003 if quick else 0.012)
    fit_steps = args.fit_steps or (4 if quick else 15)
    os.makedirs(args.out, exist_ok=True)

    import jaxgran as jg
    from jaxgran import losses
    from jaxgran.scenes import falling_pile

    solver = jg.Solver(dt=1e-5, sweeps=10)
    every = 1e-3
    k_every = int(round(every / solver.dt))
    n_steps = int(round(t_end / solver.dt))
    n_int = n_steps // k_every
    t0 = time.perf_counter()
    members = []
    for s in range(n_seeds):
        scene, params, st = falling_pile("b", n=n, seed=s)
        members.append(st)
    print(f"pile: n = {n}, {n_seeds} seeds, preset b (eps = 0.9, mu = mu_wall = 0.5, beta0 = 0.2), "
          f"dt = {solver.dt} s, {solver.sweeps} sweeps, horizon {t_end * 1e3:g} ms "
          f"(states {time.perf_counter() - t0:.1f} s)")
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]),
                                   *[m.replace(t=0.0) for m in members])
    batch = jg.init_contacts(scene, batch, solver.replace(friction=True))
    batch = batch.replace(t=jnp.zeros(n_seeds, batch.x.dtype))
    solver = solver.replace(friction=True)
    w = np.asarray(scene.mass) / np.sum(np.asarray(scene.mass))
    w = jnp.asarray(w, batch.x.dtype)

    def curves(mu_w, st):
        p = params.replace(mu_wall=mu_w)
        _, rec, info = jg.rollout(scene, p, st, solver, n_steps, record=("states", "wall_impulse"), every=k_every)
        side = rec["wall_impulse"][:, 0, 1] + rec["wall_impulse"][:, 1, 1]
        return {"z": rec["x"][..., 1] @ w, "v_z": rec["v"][..., 1] @ w, "wall": jnp.cumsum(side)}, info["overflow"]

    def tangent(mu_w, st):
        (out, bits), (dout, _) = jax.jvp(lambda m: curves(m, st), (mu_w,), (jnp.ones_like(mu_w),))
        return out, dout, bits

    run = jax.jit(jax.vmap(tangent, in_axes=(None, 0)))
    mu0 = jnp.asarray(0.5, batch.x.dtype)
    t1 = time.perf_counter()
    out, dout, bits = run(mu0, batch)
    jax.block_until_ready(dout)
    t2 = time.perf_counter()
    out_hi, _, bits_hi = run(mu0 + 0.1, batch)
    out_lo, _, bits_lo = run(mu0 - 0.1, batch)
    jax.block_until_ready(out_lo)
    t3 = time.perf_counter()
    if int(np.max(np.asarray(bits))) or int(np.max(np.asarray(bits_hi))) or int(np.max(np.asarray(bits_lo))):
        raise SystemExit("a contact buffer overflowed: set Solver capacities larger")
    print(f"forward-mode tangent of {n_seeds} runs of {n_steps} steps: {t2 - t1:.1f} s (with compilation), "
          f"then {(t3 - t2) / 2:.1f} s per batch")
    times = (np.arange(n_int) + 1) * every
    units = {"z": "m", "v_z": "m/s", "wall": "kg m/s"}
    table, useful = {}, {}
    for key in ("z", "v_z", "wall"):
        g = np.asarray(dout[key], float)                       # (seeds, K)
        fd = (np.asarray(out_hi[key], float).mean(0) - np.asarray(out_lo[key], float).mean(0)) / 0.2
        mean, std = g.mean(0), g.std(0, ddof=1)
        rel = std / np.maximum(np.abs(fd), 1e-300)
        useful[key] = useful_horizon(times, mean, std, fd, n_seeds)
        table[key] = {"t_ms": (times * 1e3).tolist(), "mean_grad": mean.tolist(), "std_grad": std.tolist(),
                      "fd_of_mean": fd.tolist(), "rel_spread": rel.tolist()}
        print(f"\nd {key}/d mu_wall ({units[key]} per unit mu_wall); useful horizon (seed mean = FD of the mean): "
              f"{useful[key] * 1e3:g} ms")
        print(f"{'t (ms)':>7} {'mean grad':>12} {'std (seeds)':>12} {'FD of mean':>12} {'std/|FD|':>9}")
        for k in range(n_int):
            print(f"{times[k] * 1e3:7.0f} {mean[k]:12.4g} {std[k]:12.4g} {fd[k]:12.4g} {rel[k]:9.3g}")

    # one horizon through the public API, reverse mode, ensemble of the same seeds
    t_mid = times[len(times) // 2]
    t4 = time.perf_counter()
    val, g_api = jg.sensitivity(losses.com_height(scene, float(t_mid)), scene, params, members[0], solver,
                                float(t_mid), wrt=("mu_wall",), every=every)
    k_mid = len(times) // 2
    print(f"\njaxgran.sensitivity (reverse, seed 0) d z({t_mid * 1e3:g} ms)/d mu_wall = "
          f"{g_api['mu_wall']:.5g} m; forward mode {np.asarray(dout['z'])[0, k_mid]:.5g} m "
          f"({time.perf_counter() - t4:.1f} s with compilation)")
    _figure(table, useful, units, n, n_seeds, os.path.join(args.out, "horizon.png"))

    fits = _fits(jg, losses, scene, members[0], fit_t, fit_steps, solver)
    with open(os.path.join(args.out, "horizon.json"), "w") as f:
        json.dump({"n": n, "seeds": n_seeds, "dt": solver.dt, "sweeps": solver.sweeps, "useful_ms":
                   {k: v * 1e3 for k, v in useful.items()}, "curves": table, "fits": fits,
                   "api_check": {"t_ms": float(t_mid * 1e3), "reverse": g_api["mu_wall"],
                                 "forward_seed0": float(np.asarray(dout["z"])[0, k_mid])}}, f, indent=1)
    print(f"\nwrote {os.path.join(args.out, 'horizon.png')} and horizon.json")


def _fits(jg, losses, scene, state, t_fit, steps, solver):
    import optax

    import jaxgran.ed
    from jaxgran import observables as ob

    truth = jg.Params(eps=0.9, mu=0.5, beta0=0.2, eps_wall=0.9, mu_wall=0.8, beta0_wall=0.2)
    start = truth.replace(mu_wall=0.3, eps=0.97)
    out = {}
    _, ed = jaxgran.ed.simulate(scene, truth, state, t_fit, every=1e-3, progress=False)
    _, cd = jg.simulate(scene, truth, state, solver, t_fit, every=1e-3, progress=False)
    for name, exp in (("cd", cd), ("ed", ed)):
        com = ob.centre_of_mass(exp, scene)
        times = exp["t"][1:]
        loss = (losses.com_height(scene, times, com["z"][1:])
                + 1e-4 * losses.com_velocity(scene, times, com["v_z"][1:]))    # 1e-4 s^2: a velocity error of 1 cm/s ~ 0.1 mm
        t0 = time.perf_counter()
        fitted, hist = jg.fit(loss, scene, start, state, solver, t_fit, wrt=("mu_wall", "eps"), every=1e-3,
                              optimizer=optax.adam(0.1), steps=steps)
        best = int(np.argmin(hist["loss"]))
        out[name] = {"mu_wall": float(fitted.mu_wall), "eps": float(fitted.eps), "loss": hist["loss"].tolist(),
                     "history_mu_wall": hist["mu_wall"].tolist(), "history_eps": hist["eps"].tolist(),
                     "best_step": best, "seconds": time.perf_counter() - t0}
        # the loss at the truth, on the CD engine: what is left when the parameters are right
        v_truth, _ = jg.sensitivity(loss, scene, truth, state, solver, t_fit, wrt=("mu_wall",), every=1e-3)
        out[name]["loss_at_truth"] = v_truth
        print(f"\nfit against the {name.upper()} experiment ({steps} adam steps, {out[name]['seconds']:.0f} s): "
              f"mu_wall {fitted.mu_wall:.4f} (truth 0.8), eps {fitted.eps:.4f} (truth 0.9); loss "
              f"{hist['loss'][0]:.3g} -> {hist['loss'][-1]:.3g} (best {hist['loss'][best]:.3g} at step {best}: "
              f"mu_wall {hist['mu_wall'][best]:.4f}, eps {hist['eps'][best]:.4f}); CD loss at the truth "
              f"{v_truth:.3g}")
    return out


def _figure(table, useful, units, n, n_seeds, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxgran.io import atomic_savefig

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    names = {"z": "centre-of-mass height z(t)", "v_z": "centre-of-mass velocity v_z(t)",
             "wall": "side-wall impulse over [0, t]"}
    for ax, key in zip(axes, ("z", "v_z", "wall")):
        c = table[key]
        t = np.asarray(c["t_ms"])
        mean, std = np.asarray(c["mean_grad"]), np.asarray(c["std_grad"])
        ax.fill_between(t, mean - std, mean + std, alpha=0.3, label=f"seeds: mean +- std ({n_seeds})")
        ax.plot(t, mean, "C0")
        ax.plot(t, c["fd_of_mean"], "k--", label="FD of the seed mean")
        ax.axvline(useful[key] * 1e3, color="C3", lw=0.8)
        ax.set_title(f"d/d mu_wall of the {names[key]}", fontsize=9)
        ax.set_xlabel("horizon t (ms)")
        ax.set_ylabel(f"{units[key]} per unit mu_wall")
    axes[0].legend(fontsize=8)
    for key in ("z", "v_z", "wall"):
        axes[3].semilogy(table[key]["t_ms"], table[key]["rel_spread"], label=key)
    axes[3].axhline(1.0, color="k", lw=0.8)
    axes[3].set_title("spread over seeds / |response|", fontsize=9)
    axes[3].set_xlabel("horizon t (ms)")
    axes[3].legend(fontsize=8)
    fig.suptitle(f"gradient horizon on the falling pile (n = {n}, preset b; red: the seed mean agrees with the FD "
                 "of the mean up to here)", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    main()

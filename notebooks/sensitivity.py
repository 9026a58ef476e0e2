# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Sensitivities of the falling pile, and fitting the wall friction with optax
#
# The falling pile of Luding et al. (1996), reduced, by contact dynamics: how its fall
# depends on the wall friction mu_w and the restitution eps, how far ahead such a gradient
# means something in a chaotic flow, and a fit of (mu_w, eps) to a synthetic experiment.
# See [docs/sensitivity.md](../docs/sensitivity.md) for what the gradients mean.
#
# 1. `jaxgran.sensitivity`: d z_com(T)/d mu_w and d z_com(T)/d eps for one initial state,
#    checked by `jaxgran.sensitivity.check` (central differences on the same realisation);
# 2. the same over an ensemble of initial states (`vmap`), at several horizons T;
# 3. `jaxgran.fit`: recover mu_w = 0.8, eps = 0.9 from a run made with them, starting at
#    mu_w = 0.3, eps = 0.97 (optax's adam; the parameters stay in range by a transform).
#
# **Wall time**, full mode (120 spheres, 3 seeds, horizons up to 12 ms; a two-sphere fit of
# 60 steps): about 15 min estimated on the shared two-core development machine under load,
# from the timings of `benchmarks/sensitivity_horizon.py` and `tests/test_fit.py` (not run
# end to end in full mode).
# `JAXGRAN_SMOKE=1` makes it tiny (40 spheres, 1 ms; no finite-difference check and no
# vmapped ensemble, each a program more to compile), which is how the test suite runs it:
# about a minute, nearly all of it compiling.  Figures show inline in a notebook; as a script
# they are written to `$JAXGRAN_OUT` (default: a new temporary directory).

# %%
import os
import tempfile

import jax
import numpy as np
import optax

import jaxgran
from jaxgran import losses, plotting, scenes

SMOKE = os.environ.get("JAXGRAN_SMOKE", "") not in ("", "0")
OUT = os.environ.get("JAXGRAN_OUT") or tempfile.mkdtemp(prefix="jaxgran-sensitivity-")
os.makedirs(OUT, exist_ok=True)
print("jax", jax.__version__, "| float64" if jax.config.jax_enable_x64 else "| float32", "| out:", OUT)

# %% [markdown]
# ## 1. One gradient, checked
#
# Gradients need a fixed number of Gauss-Seidel sweeps (`Solver(tol=0)`, the default).  The
# loss is the centre of mass's height at T (m); the gradient is in m per unit of each
# parameter.

# %%
N = 40 if SMOKE else 120
SEEDS = 2 if SMOKE else 3
T = 0.001 if SMOKE else 0.008
solver = jaxgran.Solver(dt=1e-5, sweeps=10)
scene, params, state = scenes.falling_pile("b", n=N, seed=0)
height = losses.com_height(scene, T)
value, grads = jaxgran.sensitivity(height, scene, params, state, solver, T, wrt=("mu_wall", "eps"))
print(f"z_com({T * 1e3:g} ms) = {value * 1e3:.4f} mm; d/d mu_wall = {grads['mu_wall']:.3e} m, "
      f"d/d eps = {grads['eps']:.3e} m")
if not SMOKE:   # smoke mode (the test suite) skips what compiles more programs: the check, the ensemble
    report = jaxgran.sensitivity.check(height, scene, params, state, solver, T, wrt=("mu_wall", "eps"), h=1e-2)
    print(report)

# %% [markdown]
# ## 2. Ensembles and the horizon
#
# A single trajectory of a chaotic flow gives a gradient of that trajectory; a researcher
# wants the response of the mean.  Passing a list of initial states averages the loss and
# its gradient over them (one `vmap`).  The spread over seeds grows with the horizon:
# `benchmarks/sensitivity_horizon.py` measures it; here a few horizons.

# %%
members = [scenes.falling_pile("b", n=N, seed=s)[2] for s in range(SEEDS)]
horizons = [T] if SMOKE else [0.004, 0.008, 0.012]
rows = []
for t_h in horizons:
    loss_h = height if t_h == T else losses.com_height(scene, t_h)
    # the same wrt as above: at T the single-member program is reused, not recompiled
    singles = [jaxgran.sensitivity(loss_h, scene, params, m, solver, t_h, wrt=("mu_wall", "eps"))[1]["mu_wall"]
               for m in members]
    mean = np.mean(singles)
    if not SMOKE:   # one vmapped run of all members: the same mean
        _, mean_grads = jaxgran.sensitivity(loss_h, scene, params, members, solver, t_h, wrt=("mu_wall", "eps"),
                                            ensemble=SEEDS)
        mean = mean_grads["mu_wall"]
    rows.append((t_h, mean, np.std(singles)))
    print(f"T = {t_h * 1e3:g} ms: ensemble d z/d mu_wall = {mean:.3e} m, spread over seeds {np.std(singles):.2e} m")

ax = plotting.new_axes(figsize=(5, 3.5))
t_ms = [r[0] * 1e3 for r in rows]
ax.errorbar(t_ms, [r[1] for r in rows], yerr=[r[2] for r in rows], marker="o", capsize=3)
ax.set_xlabel("horizon T (ms)")
ax.set_ylabel("d z_com(T) / d mu_wall (m)")
plotting.show(ax, "sensitivity_horizon", OUT)

# %% [markdown]
# ## 3. Fitting (mu_w, eps) with optax
#
# On the pile a fit of one realisation follows the scatter of its gradients (section 2;
# docs/sensitivity.md measures it), so the fit here is on a scene whose gradients are
# clean: a sphere launched sliding along a rough floor (mu_w brakes it) into a resting one
# (eps sets how much momentum passes on).  The "experiment" is a CD run with mu_w = 0.8 and
# eps = 0.9; the loss is the mean squared distance of both centres from the experiment's
# at every millisecond (m^2).  `fit` keeps 0 <= eps <= 1 and mu_w >= 0 on every iterate
# (a sigmoid and a softplus) and returns the last iterate and the history.

# %%
import jax.numpy as jnp

R = 5e-4
pair = jaxgran.Scene(radius=jnp.full(2, R), mass=jnp.full(2, 1e-6), walls=jaxgran.Walls(bottom=0.0))
pair_state = jaxgran.State(jnp.asarray(np.array([[0.0, R], [3e-3, R]])),
                           jnp.asarray(np.array([[0.3, 0.0], [0.0, 0.0]])), jnp.zeros(2))
T_FIT = 0.002 if SMOKE else 0.03
STEPS = 2 if SMOKE else 60
truth = jaxgran.Params(eps=0.9, mu=0.5, beta0=0.2, eps_wall=0.9, mu_wall=0.8, beta0_wall=0.2)
fit_solver = jaxgran.Solver(dt=1e-5, sweeps=4)
_, experiment = jaxgran.simulate(pair, truth, pair_state, fit_solver, T_FIT, every=1e-3, progress=False)
fit_loss = losses.trajectory(experiment["t"][1:], experiment["x"][1:])
fitted, history = jaxgran.fit(fit_loss, pair, truth.replace(mu_wall=0.3, eps=0.97), pair_state, fit_solver, T_FIT,
                              wrt=("mu_wall", "eps"), every=1e-3, optimizer=optax.adam(0.1), steps=STEPS)
print(f"fitted mu_wall = {fitted.mu_wall:.4f} (truth 0.8), eps = {fitted.eps:.4f} (truth 0.9)")

axes = plotting.new_axes(figsize=(10, 3.5), ncols=2)
axes[0].semilogy(history["loss"])
axes[0].set_xlabel("step")
axes[0].set_ylabel("loss (m^2)")
axes[1].plot(history["mu_wall"], label="mu_wall")
axes[1].plot(history["eps"], label="eps")
axes[1].axhline(0.8, color="C0", ls=":")
axes[1].axhline(0.9, color="C1", ls=":")
axes[1].set_xlabel("iterate")
axes[1].legend()
plotting.show(axes, "sensitivity_fit", OUT)

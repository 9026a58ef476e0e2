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
# # jaxgran quickstart
#
# A small version of the falling pile of Luding, Duran, Clement and Rajchenbach (1996):
# glass spheres (d = 1 mm) on a triangular lattice between two walls 20.2 d apart, the
# bottom removed at t = 0, simulated by contact dynamics.  We
#
# 1. build the scene with `jaxgran.scenes.falling_pile`,
# 2. run it with `jaxgran.simulate` and plot snapshots and the centre-of-mass height,
# 3. sweep four (mu, eps) pairs at once with `jax.vmap` over `jaxgran.rollout`,
# 4. differentiate the mean height after 200 steps with respect to the friction mu,
# 5. write the run for ParaView and OVITO, make a movie, and compute standard profiles.
#
# **Wall time**, full mode (390 spheres, 20 ms, 200-step sweep and gradient): 6.5 min
# measured as a script on the shared two-core development machine under a load of about
# 10, including the one-time relaxation of the 390-sphere pile (cached afterwards).
# `JAXGRAN_SMOKE=1` makes it tiny (40 spheres, few steps), which is how the test suite
# runs it (about a minute, nearly all of it compiling).  Figures show inline in a
# notebook; run as a plain script (`python notebooks/quickstart.py`) they are written to
# `$JAXGRAN_OUT` (default: a new temporary directory).

# %%
import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

import jaxgran
from jaxgran import analysis, io, plotting, scenes

SMOKE = os.environ.get("JAXGRAN_SMOKE", "") not in ("", "0")
OUT = os.environ.get("JAXGRAN_OUT") or tempfile.mkdtemp(prefix="jaxgran-quickstart-")
os.makedirs(OUT, exist_ok=True)
print("jax", jax.__version__, "| float64" if jax.config.jax_enable_x64 else "| float32", "| out:", OUT)

# %% [markdown]
# ## 1. The scene
#
# `falling_pile` returns a `Scene` (radii, masses, walls, gravity), the paper's `Params`
# (preset "b": eps = eps_wall = 0.9, mu = mu_wall = 0.5, beta0 = 0.2) and the initial
# `State` (random velocities with rms 0.05 m/s).  Rows alternate 20 and 19 spheres; the
# paper uses 1562, here fewer.

# %%
N = 40 if SMOKE else 390
scene, params, state = scenes.falling_pile("b", n=N, bottom=False)
solver = jaxgran.Solver(dt=1e-5, sweeps=20)
print(f"{scene.n} spheres, walls {scene.walls.present()}, params {params}")

# %% [markdown]
# ## 2. Simulate and plot
#
# `simulate` runs in compiled chunks, checks the contact buffers after each, and returns
# the final state and the records (NumPy arrays) every `every` seconds.

# %%
T_END = 0.002 if SMOKE else 0.02
final, rec = jaxgran.simulate(scene, params, state, solver, T_END,
                              record=("states", "impacts"), every=1e-3, progress=not SMOKE)
print(f"t = {float(final.t):.4f} s, max overlap {rec['info']['max_overlap']:.2e} m, "
      f"regrowths {rec['info']['regrowths']}")

axes = plotting.new_axes(figsize=(10, 5), ncols=2)
plotting.plot_snapshots(rec, scene, np.linspace(0, T_END, 3), ax=axes[0], color_by="impacts")
plotting.plot_com_height(rec, scene, ax=axes[1])
plotting.show(axes, "quickstart_run", OUT)

# %% [markdown]
# ## 3. A batched parameter sweep with `jax.vmap`
#
# `rollout` is the pure, fixed-length run that composes with `jit`, `vmap` and `grad`.
# Its contact buffers must be sized outside the trace (`init_contacts`), and the caller
# checks `info["overflow"]` (nonzero: a buffer was too small; `simulate` handles that
# automatically, `rollout` does not).  All `Params` fields get a batch axis of 4.  We start
# from the end of the run above, when the spheres are in contact and friction matters.

# %%
N_STEPS = 20 if SMOKE else 200
state0 = jaxgran.init_contacts(scene, final, solver)


def mean_height(p):
    final, _, info = jaxgran.rollout(scene, p, state0, solver, N_STEPS)
    return final.x[:, 1].mean(), info["overflow"]


mus = jnp.asarray([0.1, 0.5, 0.1, 0.5])
epss = jnp.asarray([0.8, 0.8, 0.95, 0.95])
batch = jax.tree.map(lambda leaf: jnp.broadcast_to(jnp.asarray(leaf), mus.shape), params)
batch = batch.replace(mu=mus, mu_wall=mus, eps=epss, eps_wall=epss)
heights, overflow = jax.jit(jax.vmap(mean_height))(batch)
assert not np.any(np.asarray(overflow)), f"contact buffers overflowed: {overflow}"
for m, e, h in zip(mus, epss, heights):
    print(f"mu = mu_wall = {float(m):.2f}, eps = eps_wall = {float(e):.2f}: mean height after {N_STEPS} "
          f"steps {float(h) * 1e3:.6f} mm ({float(h - heights[0]) * 1e9:+.2f} nm from the first)")

# %% [markdown]
# ## 4. Gradients with `jax.grad`
#
# d(mean height)/d(mu) and d(mean height)/d(mu_wall) after `N_STEPS` steps, in one
# reverse pass.  With equal masses the mean height is the centre of mass, which the
# particle-particle forces (internal, equal and opposite) cannot move by themselves:
# mu acts on it only indirectly, through how the spheres then meet the walls, while
# mu_wall acts directly.  Hard contacts make a run piecewise smooth: the gradient is
# that of the current sequence of contacts (see the conventions on gradients).  We
# compare with central finite differences computed with the batched function of the
# sweep (already compiled); in float32 and across contact events they are a rough check.

# %%
def height_of(mu, mu_wall):
    return mean_height(params.replace(mu=mu, mu_wall=mu_wall))[0]


mu0 = jnp.asarray(params.mu)
mu_wall0 = jnp.asarray(params.mu_wall)
g_mu, g_mu_wall = jax.jit(jax.grad(height_of, argnums=(0, 1)))(mu0, mu_wall0)
h = 0.05
fd_batch = jax.tree.map(lambda leaf: jnp.broadcast_to(jnp.asarray(leaf), (4,)), params)
fd_batch = fd_batch.replace(mu=mu0 + jnp.asarray([h, -h, 0, 0]), mu_wall=mu_wall0 + jnp.asarray([0, 0, h, -h]))
fd_heights, _ = jax.jit(jax.vmap(mean_height))(fd_batch)
fd_mu = (fd_heights[0] - fd_heights[1]) / (2 * h)
fd_mu_wall = (fd_heights[2] - fd_heights[3]) / (2 * h)
print(f"d(mean height)/d(mu)      at mu = {float(mu0)}: autodiff {float(g_mu):+.3e} m, "
      f"central difference (h = {h}) {float(fd_mu):+.3e} m")
print(f"d(mean height)/d(mu_wall) at mu_wall = {float(mu_wall0)}: autodiff {float(g_mu_wall):+.3e} m, "
      f"central difference (h = {h}) {float(fd_mu_wall):+.3e} m")
assert np.isfinite(float(g_mu)) and np.isfinite(float(g_mu_wall))

# %%
ax = plotting.new_axes(figsize=(5, 3.5))
dh = (np.asarray(heights, float) - float(heights[0])) * 1e9
ax.plot(np.asarray(mus[:2]), dh[:2], "o-", label="eps = 0.8")
ax.plot(np.asarray(mus[2:]), dh[2:], "s-", label="eps = 0.95")
ax.set_xlabel("mu = mu_wall")
ax.set_ylabel(f"mean height after {N_STEPS} steps\nminus the first pair's (nm)")
ax.legend()
plotting.show(ax, "quickstart_sweep", OUT)

# %% [markdown]
# ## 5. Outputs: ParaView, OVITO, a movie, standard profiles
#
# `io.export_vtk` writes a VTP file per frame and a PVD index (open `run.pvd` in
# ParaView; glyph the points by `radius` with scale factor 2 for spheres of the right
# size); `io.export_xyz` writes extended XYZ for OVITO; `plotting.animate` makes a movie
# (inline in a notebook).  `jaxgran.analysis` has packing fraction, velocity and
# granular-temperature profiles along the channel, coordination numbers and stress
# tensors (these two from the contact record, `record=(..., "contacts")` in either engine).

# %%
vtk = io.export_vtk(os.path.join(OUT, "paraview", "run"), scene, rec)
xyz = io.export_xyz(os.path.join(OUT, "run.xyz"), scene, rec)
print(f"ParaView: {vtk[0]} ({len(vtk) - 1} frames); OVITO: {xyz}")
movie = plotting.animate(scene, rec, None if plotting.in_notebook() else os.path.join(OUT, "quickstart"),
                         color_by="speed")
movie

# %%
k = len(rec["t"]) - 1
phi = analysis.packing_fraction(rec, scene, k, width=2e-3)
temp = analysis.granular_temperature(rec, scene, k, width=2e-3)
u = analysis.velocity_profile(rec, scene, k, width=2e-3)
axes = plotting.new_axes(figsize=(10, 3.5), ncols=3)
for ax, val, label in ((axes[0], phi["phi"], "packing fraction"), (axes[1], u["u"][:, 1], "mean v_y (m/s)"),
                       (axes[2], temp["T"], "granular temperature (m$^2$/s$^2$)")):
    ax.plot(val, phi["centres"] * 1e3, "o-")
    ax.set_xlabel(label)
axes[0].set_ylabel("height (mm)")
plotting.show(axes, "quickstart_profiles", OUT)

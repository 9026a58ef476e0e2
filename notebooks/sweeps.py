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
# # Parameter sweeps
#
# The paper varied the wall friction and the restitution one run at a time. Here a whole
# (mu_w, eps) grid runs as one compiled, vectorised contact-dynamics program
# (`jaxgran.sweep`), the same grid by the event-driven engine in a process pool
# (`jaxgran.ed.sweep`), and the crack map (`jaxgran.crackmap`) on a small grid. See
# docs/sweeps.md.
#
# **Wall time**, full mode (390 spheres; a 3 x 3 CD grid over 10 ms; a 3 x 2 x 2 ED crack
# map over 40 ms): 27 s as a script on the idle two-core development machine, with one JAX
# device per core (0.79 GB peak; 42 s on one device before session 12, 3 min 39 s under a
# load of about 7), most of it the CD sweep and its compilation; CD and ED
# then agree on every member's centre-of-mass drop within 1 um. `JAXGRAN_SMOKE=1` makes it
# tiny (20 spheres, 1 ms), which is how the test suite runs it (20-36 s, nearly all of it
# compiling). Figures show inline in a notebook; run as a script they are
# written to `$JAXGRAN_OUT` (default: a new temporary directory).

# %%
import concurrent.futures
import os
import tempfile

import jax
import numpy as np
from matplotlib.figure import Figure

import jaxgran as jg
from jaxgran import crackmap, ed, plotting, scenes

SMOKE = os.environ.get("JAXGRAN_SMOKE", "") not in ("", "0")
if not SMOKE:
    # one JAX device per core, so that jaxgran.sweep runs each device's share of the grid
    # on its own core; possible only before JAX's first computation (a rerun of this cell
    # keeps the devices JAX started with)
    try:
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)
    except RuntimeError:
        print("JAX has started already: keeping its", jax.device_count(), "device(s)")
OUT = os.environ.get("JAXGRAN_OUT") or tempfile.mkdtemp(prefix="jaxgran-sweeps-")
os.makedirs(OUT, exist_ok=True)
print("jax", jax.__version__, "| devices:", jax.device_count(), "| out:", OUT)

# smoke mode builds the very program of tests/test_sweep.py (20 spheres, a 4 x 4 grid, 10
# sweeps), so the suite compiles it once and loads it from JAX's persistent cache here
N = 20 if SMOKE else 390
T_END = 1e-3 if SMOKE else 1e-2
EVERY = 5e-4 if SMOKE else 1e-3
SOLVER = jg.Solver(dt=1e-5, sweeps=10 if SMOKE else 20)

# %% [markdown]
# ## 1. A grid of parameters
#
# `jaxgran.grid` is the outer product of named value lists. `eps` alone also sets
# `eps_wall` (and `mu` sets `mu_wall`) unless those are named; fields not named keep the
# base parameters' values (here the paper's preset (a)).

# %%
scene, params, state = scenes.falling_pile("a", n=N, relaxed=not SMOKE)
grid = jg.grid(base=params, mu_wall=[0.0, 1.0, 2.0, 5.0] if SMOKE else [0.0, 1.0, 5.0],
               eps=[0.8, 0.85, 0.9, 0.95] if SMOKE else [0.8, 0.9, 0.98])
p, coords = grid
print({k: v.tolist() for k, v in coords.items()})

# %% [markdown]
# ## 2. One compiled program for the whole grid
#
# `jaxgran.sweep` runs the CD run over the members as one program, with buffers sized for
# the worst one; an overflow in any member regrows them and redoes that chunk for the batch.
# The batch axis is sharded over all devices; with a device per core each maps its share,
# and on a single CPU device the batch is vmapped, its sweeps on every core
# (`res.info["batching"]` says which ran). Only what `observe` names is kept.

# %%
res = jg.sweep(scene, grid, state, SOLVER, T_END, every=EVERY,
               observe=("states", "com", "wall_impulse", "first_crack"))
print(res.size, "members in", round(res.info["wall_time_s"], 1), "s; regrowths:", res.info["regrowths"],
      "| batching:", res.info["batching"])

# %%
fig = Figure(figsize=(6, 4), layout="constrained")
ax = fig.subplots()
for b in range(res.size):
    ax.plot(res.t * 1e3, (res.observed["com"][b, :, 1] - res.observed["com"][b, 0, 1]) * 1e3,
            label=f"mu_w={coords['mu_wall'][b]:g}, eps={coords['eps'][b]:g}")
ax.plot(res.t * 1e3, -0.5 * 9.81 * res.t ** 2 * 1e3, "k:", label="free fall")
ax.set_xlabel("t (ms)")
ax.set_ylabel("centre-of-mass drop (mm)")
ax.legend(fontsize=7)
plotting.show(fig, "sweeps_com", OUT)

# %% [markdown]
# `sel` picks members by their coordinates; `to_npz` / `SweepResult.from_npz` save and load
# a sweep without pickle.

# %%
one = res.sel(mu_wall=coords["mu_wall"][-1], eps=coords["eps"][-1])
path = res.to_npz(os.path.join(OUT, "sweep.npz"))
back = jg.SweepResult.from_npz(path)
print(one.observed["com"].shape, np.array_equal(back.observed["com"], res.observed["com"]))

# %% [markdown]
# ## 3. The same grid by the event-driven engine
#
# `jaxgran.ed.sweep` takes the same arguments (no solver) and returns the same result: one
# member per worker of a `concurrent.futures` executor (default: a process pool, one per
# core). Its workers are spawned: each imports the main module, so a script that uses the
# default pool must keep its top-level work under `if __name__ == "__main__":`. A notebook
# kernel needs no guard; run as a script (and in smoke mode), this notebook uses threads.

# %%
pool = None if (plotting.in_notebook() and not SMOKE) else concurrent.futures.ThreadPoolExecutor(2)
res_ed = ed.sweep(scene, grid, state, T_END, every=EVERY, observe="com", executor=pool)
drop = lambda r: (r.observed["com"][:, -1, 1] - r.observed["com"][:, 0, 1]) * 1e3
for b in range(res.size):
    print(f"mu_w={coords['mu_wall'][b]:4g} eps={coords['eps'][b]:4g}: drop CD {drop(res)[b]:.3f} mm, "
          f"ED {drop(res_ed)[b]:.3f} mm")

# %% [markdown]
# ## 4. The crack map on a small grid
#
# `jaxgran crackmap` (or `jaxgran.crackmap.crackmap`) runs seeds x (mu_w, eps) and writes the
# heat maps of the crack probability, the first-crack time and the mean deceleration, with a
# CSV beside the PNG. The full map of the paper's pile is in docs/crackmap/.

# %%
cm = crackmap.crackmap("a", mu_wall=[0.0, 5.0] if SMOKE else [0.0, 1.0, 10.0], eps=[0.8, 0.95],
                       seeds=2, engine="ed", out=OUT, n=60 if SMOKE else N, t_end=2e-3 if SMOKE else 0.04,
                       relaxed=not SMOKE, executor=pool)
for row in cm["rows"]:
    print(row)
print(cm["paths"])
plotting.show(crackmap.plot(cm["rows"], "small crack map (ED)"), "sweeps_crackmap", OUT)
if pool is not None:
    pool.shutdown()

# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The paper's experiment: dynamic arches, stick-slip, spins
#
# Luding, Duran, Clement and Rajchenbach (1996) drop a relaxed pile of 1562 glass
# spheres in a channel 20.2 d wide by removing its bottom.  This notebook
#
# 1. loads the paper's relaxed pile (`scenes.falling_pile`; the default seed ships with
#    jaxgran) and runs it with the event-driven engine (seconds),
# 2. measures the paper's observables: collisions per ms, the pressure profile, the
#    sticking of particle #371 at the wall, the spin alternation, cracks,
# 3. draws the paper's Figures 1, 2 and 6 (`jaxgran.figures`),
# 4. runs contact dynamics on the same pile and compares the two engines.
#
# Runs as a script; figures go to `$JAXGRAN_OUT` (default: a temporary directory).
# `JAXGRAN_SMOKE=1` makes it tiny (120 spheres, 20 ms), which is how the tests run it.

# %%
import os
import tempfile

import numpy as np

from jaxgran import figures, io, paper, scenes
from jaxgran import observables as ob

SMOKE = os.environ.get("JAXGRAN_SMOKE") == "1"
OUT = os.environ.get("JAXGRAN_OUT") or tempfile.mkdtemp(prefix="jaxgran-paper-")
N = 120 if SMOKE else scenes.PAPER_N
T_END = 0.02 if SMOKE else paper.PAPER_T_END

# %% [markdown]
# ## 1. The event-driven run of preset (b)
# `paper.run` builds the relaxed pile (bottom removed at t = 0) and records states,
# collisions, impulses and wall impulses every millisecond.

# %%
scene, params, final, rec, meta = paper.run("b", "ed", n=N, t_end=T_END)
print(f"{meta['n_collisions']} collisions in {meta['wall_seconds']:.1f} s")

# %% [markdown]
# ## 2. Observables
# The mean collision rate rises when the dynamic arch forms; the pressure profile
# pp(z) jumps by orders of magnitude; #371 may stick at the right wall.

# %%
nc = ob.collision_rate(rec).mean(axis=1)
print("mean N_c per ms, every 5 ms:", np.round(nc[4::5], 2))
com = ob.centre_of_mass(rec, scene)
print(f"centre of mass falls {1e3 * (com['z'][0] - com['z'][-1]):.2f} mm; v = {com['v_z'][-1]:.3f} m/s "
      f"(free fall {-9.81 * T_END:.3f})")
tracked = paper.paper_particles(N)
print("sticking episodes of #%d (s):" % tracked[0], ob.stick_episodes(rec, scene, tracked[0] - 1))
frac, pairs = ob.spin_alternation(rec, scene, T_END)
print(f"opposite spins among {pairs} touching pairs: {frac:.2f} (uncorrelated: 0.5)")
print("first crack:", ob.first_crack(rec, scene))

# %% [markdown]
# ## 3. Figures

# %%
paths = paper.write_figures(rec, scene, "b", "ed", OUT, numbers=(1, 2, 6), meta=meta)
print("\n".join(p for p in paths if p.endswith(".png")))
fig, data = figures.figure5(rec, scene, times=paper.figure_times(5, "b", T_END, 1e-3))
io.atomic_savefig(fig, os.path.join(OUT, "K_profiles.png"))

# %% [markdown]
# ## 4. The same pile by contact dynamics
# (about three minutes for the paper's pile on two CPU cores; seconds in smoke mode)

# %%
t_cd = 0.004 if SMOKE else T_END
scene_cd, _, _, rec_cd, meta_cd = paper.run("b", "cd", n=N, t_end=t_cd)
_, _, _, rec_ed, _ = paper.run("b", "ed", n=N, t_end=t_cd)
table = paper.compare(rec_cd, rec_ed, scene_cd, times=(t_cd / 2,))
for key in ("com_z_max_diff", "fall_cd", "fall_ed", "transfer_cd", "transfer_ed"):
    print(f"{key:16s} {table[key]:.4g}")

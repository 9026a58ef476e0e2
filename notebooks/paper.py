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
# # The paper's study: dynamic arches, stick-slip, spins (Figs. 1-7, both presets)
#
# Luding, Duran, Clement and Rajchenbach (1996) drop a relaxed pile of 1562 glass
# spheres (d = 1 mm) in a channel 20.2 d wide by removing its bottom, with two
# parameter sets: (a) strong wall friction (eps = 0.96, eps_w = 0.92, mu = 0.5,
# mu_w = 1.0) and (b) weak wall friction (eps = eps_w = 0.9, mu = mu_w = 0.5).  This
# notebook runs both with the event-driven engine, measures the paper's observables and
# draws its Figures 1-7 (`jaxgran.figures`), then says what agrees with the paper.
#
# **Wall time**, full mode (`JAXGRAN_SMOKE` unset: 1562 spheres to 0.1 s, both presets):
# 4.5 min measured as a script on the shared two-core development machine under a load
# of about 10 (the two ED runs 5 s, the 14 figures about 1.5 min, the 51-frame movie about
# 3 min); smoke mode (`JAXGRAN_SMOKE=1`, the tests): 120 spheres to 12 ms, 20 s.  Figures
# show inline in a notebook; run as a script they are written to `$JAXGRAN_OUT` (default:
# the current directory).  The same figures from the command line:
# `jaxgran paper --all --preset b --engine ed --out figs --animate`.

# %%
import os

import numpy as np

from jaxgran import observables as ob
from jaxgran import paper, plotting, scenes

SMOKE = os.environ.get("JAXGRAN_SMOKE", "") not in ("", "0")
N = 120 if SMOKE else scenes.PAPER_N
T_END = 0.012 if SMOKE else paper.PAPER_T_END

# %% [markdown]
# ## 1. The event-driven runs
# `paper.run` builds the relaxed pile (shipped with jaxgran for the paper's 1562 spheres
# and seed 0; other sizes are relaxed once and cached), removes the bottom at t = 0 and
# records states, collisions, impulses and wall impulses every millisecond.

# %%
runs = {}
for preset in ("a", "b"):
    scene, params, final, rec, meta = paper.run(preset, "ed", n=N, t_end=T_END)
    runs[preset] = (scene, rec)
    print(f"({preset}) {params}: {meta['n_collisions']} collisions in {meta['wall_seconds']:.1f} s")

# %% [markdown]
# ## 2. The paper's observables
# The collision rate N_c per particle per ms rises when a dynamic arch forms, the
# centre of mass lags behind free fall because the walls brake the pile, the tracked
# sphere #371 at the right wall may stick (V_z = omega r), touching spinning neighbours
# tend to spin in opposite senses, and the pile may crack.

# %%
for preset, (scene, rec) in runs.items():
    nc = ob.collision_rate(rec).mean(axis=1)
    com = ob.centre_of_mass(rec, scene)
    tracked = paper.paper_particles(N)
    frac, pairs = ob.spin_alternation(rec, scene, T_END)
    print(f"--- preset ({preset})")
    print(f"  peak mean N_c {nc.max():.2f} per ms at {1e3 * rec['t'][1 + int(np.argmax(nc))]:.0f} ms")
    print(f"  centre of mass: v = {com['v_z'][-1]:.3f} m/s at {T_END:g} s (free fall {-9.81 * T_END:.3f})")
    print(f"  sticking episodes of #{tracked[0]}: {len(ob.stick_episodes(rec, scene, tracked[0] - 1))}")
    print(f"  opposite spins among {pairs} touching pairs: {frac:.2f} (uncorrelated: 0.5)")
    print(f"  first crack: {ob.first_crack(rec, scene)}")

# %% [markdown]
# ## 3. Figures 1-7
# Fig. 1 snapshots coloured by collisions per ms; 2 V_z and omega r of #371 with -g t;
# 3 omega of #371, #390, #409, #428; 4 their collisions per ms; 5 K(z) at several
# times; 6 the pressure pp(z); 7 the spin map and the velocity-change lines.  A short
# run (smoke mode) shows times spread over the run instead of the paper's.

# %%
for preset, (scene, rec) in runs.items():
    for k in range(1, 8):
        fig, data = paper.make_figure(k, rec, scene, preset, "ed")
        plotting.show(fig, f"figure{k}-{preset}-ed")

# %% [markdown]
# ## 4. A movie of preset (b)
# Coloured by collisions per ms: the dynamic arch is the bright band.  `animate` returns
# an inline HTML animation in a notebook (`path=None`) and writes an MP4 (with ffmpeg)
# or a GIF otherwise.

# %%
scene, rec = runs["b"]
frames = np.arange(0, len(rec["t"]), 1 if SMOKE else 2)
if plotting.in_notebook():
    from IPython.display import display
    display(plotting.animate(scene, rec, None, color_by="impacts", frames=frames))
else:
    print("movie:", plotting.animate(scene, rec, os.path.join(os.environ.get("JAXGRAN_OUT", "."), "pile-b-ed"),
                                     color_by="impacts", frames=frames))

# %% [markdown]
# ## 5. What agrees with the paper
# From the README's findings (ED seeds 0-7 of both presets, CD seed 0, full pile to
# 0.1 s; `python benchmarks/reports/paper_findings.py` regenerates them):
#
# * **(a) homogeneous deceleration by strong wall friction: yes.**  N_c rises from about
#   15 ms and stays high; the pile ends at -0.78 to -0.81 m/s against -0.98 m/s in free fall.
# * **(a) #371 sticks and slips several times: yes** (3-9 episodes per run).
# * **(a) many cracks: partly**: an opening spanning the channel appears, but late and low.
# * **(b) a dynamic arch after a fast fall: yes, mostly later** (the N_c peak at 60-99 ms in
#   ED, 59 ms in CD, the paper's 56-68 ms); its pressure peak is stronger than the paper's.
# * **(b) one dominant crack below the arch, and #371 sticking at 0.055 s: no.**
# * **Alternating spins along lines of strong pressure: yes** (57-63 % of touching
#   spinning pairs have opposite spins; uncorrelated: 50 %).
#
# The smoke run above is too short and too small for these numbers; run it in full mode.

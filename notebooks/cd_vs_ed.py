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
# # Contact dynamics against event-driven dynamics
#
# jaxgran has two engines for the same hard spheres and the same collision law
# (`jaxgran.collision`, the paper's eqs. 1-3):
#
# * **CD** (`jaxgran.simulate`): contact dynamics in JAX.  Every time step solves all
#   contacts *at once* (projected Gauss-Seidel on the impulses): impacts that touch
#   each other in one step are **simultaneous**.
# * **ED** (`jaxgran.ed.simulate`): event-driven, exact flights between instantaneous
#   binary collisions, one at a time: impacts are **sequential**.
#
# Where a collision is isolated the two agree exactly.  Where spheres touch while they
# are hit, they differ, and the two smallest examples show how, each with its closed
# form: Newton's cradle and a two-ball stack dropped on the floor.  Then the paper's pile
# in both engines.
#
# **Wall time**, full mode (`JAXGRAN_SMOKE` unset: 1562 spheres, 0.05 s in each engine, CD at
# `Solver.preset("paper")`, ED at tc = 1e-8 s): 24 s measured as a script on the idle two-core
# development machine (0.94 GB peak; ED's run of the pile 0.6 s).  Smoke mode (`JAXGRAN_SMOKE=1`, the
# tests): 120 spheres, 4 ms, about a minute, most of it compiling.  Figures show inline
# in a notebook; run as a script they are written to `$JAXGRAN_OUT` (default: the current
# directory).

# %%
import os

import numpy as np

import jaxgran as jg
import jaxgran.ed as ed
from jaxgran import accuracy, analysis, observables, paper, plotting, scenes

SMOKE = os.environ.get("JAXGRAN_SMOKE", "") not in ("", "0")
D, R = 1e-3, 0.5e-3
MASS = 2500.0 * np.pi * D**3 / 6     # a 1 mm glass bead, kg
U = 0.1                              # impact speed, m/s
SOLVER = jg.Solver(dt=1e-5, sweeps=50)


def smooth(eps):
    """Frictionless, so that only the normal impulses matter."""
    return jg.Params(eps=eps, mu=0.0, beta0=0.0, eps_wall=eps, mu_wall=0.0, beta0_wall=0.0)


def both(scene, state, params, t_end=4e-3):
    """Final velocities (N, 2) of the ED run (TC model off: purely sequential) and the CD run."""
    f_ed, _ = ed.simulate(scene, params, state, t_end, tc=0.0)
    f_cd, _ = jg.simulate(scene, params, state, SOLVER, t_end, progress=False)
    return np.asarray(f_ed.v, float), np.asarray(f_cd.v, float)


# %% [markdown]
# ## 1. Newton's cradle
#
# Three equal balls in a row, touching (gaps of 1 nm), the first hitting the other two at
# speed U, no gravity.
#
# *Sequential* (ED): ball 1 hits ball 2, which then hits ball 3.  A binary collision of
# equal masses with restitution e leaves the hit ball with (1 + e)/2 of the speed, so the
# last ball leaves with **U ((1 + e)/2)^2** (for e = 1: all of it, the toy's behaviour).
#
# *Simultaneous* (CD): both contacts are resolved together.  With impulses P1 (balls 1-2)
# and P2 (2-3), momentum gives v1 = U - P1/m, v2 = (P1 - P2)/m, v3 = P2/m; restitution at
# contact 1 asks v2 - v1 = e U and contact 2, which did not approach, may not close,
# v3 >= v2.  Both impulses act, so v2 = v3, and **v = U ((1 - 2e)/3, (1 + e)/3, (1 + e)/3)**:
# for e = 1, (-1/3, 2/3, 2/3), which conserves energy too but is not what a cradle does.

# %%
# Both examples use one scene of three balls and a floor far below (no gravity), so that
# CD compiles once for both; the stack parks its third ball out of the way, at rest.
SCENE = jg.Scene(radius=np.full(3, R), mass=np.full(3, MASS), walls=jg.Walls(bottom=0.0), gravity=(0.0, 0.0))


def cradle():
    x = np.array([[k * (D + 1e-9), 10 * D] for k in range(3)])
    x[0, 0] -= 0.2 * D
    v = np.zeros((3, 2))
    v[0, 0] = U
    return SCENE, jg.State(x=x, v=v, omega=np.zeros(3), t=0.0)


rows = []
for e in (1.0, 0.9, 0.5):
    v_ed, v_cd = both(*cradle(), smooth(e))
    sequential_last = ((1 + e) / 2) ** 2
    simultaneous = np.array([(1 - 2 * e) / 3, (1 + e) / 3, (1 + e) / 3])
    rows.append((e, v_ed[:, 0] / U, sequential_last, v_cd[:, 0] / U, simultaneous))
    print(f"e = {e}: ED v/U = {np.round(v_ed[:, 0] / U, 4)} (last ball, closed form {sequential_last:.4f}); "
          f"CD v/U = {np.round(v_cd[:, 0] / U, 4)} (closed form {np.round(simultaneous, 4)})")
    assert abs(v_ed[2, 0] / U - sequential_last) < 1e-9
    assert np.allclose(v_cd[:, 0] / U, simultaneous, atol=0.01)

# %% [markdown]
# (For e < 1 the first two balls of the ED run keep moving slowly and collide again; the
# last ball's speed is final after its one collision.)

# %%
ax = plotting.new_axes(figsize=(6, 3.2))
ball = np.arange(1, 4)
for (e, ved, _, vcd, simul), mk in zip(rows, "os^"):
    ax.plot(ball - 0.08, ved, mk + "-", color="tab:blue", label=f"ED (sequential), e = {e}")
    ax.plot(ball + 0.08, vcd, mk + "--", color="tab:orange", label=f"CD (simultaneous), e = {e}")
    ax.plot(ball + 0.08, simul, "k+", ms=10)
ax.set_xticks(ball)
ax.set_xlabel("ball")
ax.set_ylabel("final velocity / U")
ax.set_title("Newton's cradle (+: simultaneous closed form)")
ax.legend(fontsize=6, ncol=2)
plotting.show(ax, "cradle")

# %% [markdown]
# ## 2. A two-ball stack dropped on the floor
#
# Ball A on the floor side, ball B touching it on top, both moving down at U (no gravity,
# so that only the impact matters).
#
# *Sequential* (ED): A bounces off the floor (+e U), then meets B; after that A is thrown
# back into the floor and may catch B again: an alternating series, exact by iterating
# the two binary rules (floor: v_A -> -e v_A; pair, equal masses: the relative velocity
# reverses times e, the total momentum stays).  After the first pair collision
# v_B = U (e^2 + 2e - 1)/2.
#
# *Simultaneous* (CD): the floor contact and the pair contact act together, and the
# stack bounces as one body: **v_A = v_B = e U**.

# %%
def stack():
    x = np.array([[0.0, R + 0.05 * D], [0.0, 3 * R + 0.05 * D + 1e-9], [10 * D, 10 * D]])
    v = np.array([[0.0, -U], [0.0, -U], [0.0, 0.0]])
    return SCENE, jg.State(x=x, v=v, omega=np.zeros(3), t=0.0)


def sequential_stack(e, u=1.0):
    """(v_A, v_B) after the whole sequence of binary collisions (A below B, floor under A)."""
    va, vb = -u, -u
    while True:
        if va < 0:                       # A is on the floor, moving into it
            va = -e * va
        elif va > vb:                    # A is under B and catching it up
            total, rel = va + vb, -e * (vb - va)
            va, vb = (total - rel) / 2, (total + rel) / 2
        else:
            return va, vb


for e in (1.0, 0.9, 0.5):
    v_ed, v_cd = both(*stack(), smooth(e))
    seq = np.array(sequential_stack(e))
    v_ed, v_cd = v_ed[:2, 1] / U, v_cd[:2, 1] / U       # A and B; the parked ball stays at rest
    print(f"e = {e}: ED v/U = {np.round(v_ed, 4)} (sequential closed form {np.round(seq, 4)}); "
          f"CD v/U = {np.round(v_cd, 4)} (simultaneous: both {e})")
    assert np.allclose(v_ed, seq, atol=1e-9)
    assert np.allclose(v_cd, e, atol=0.01)

# %% [markdown]
# ## 3. The paper's pile in both engines
#
# The same relaxed pile (`scenes.falling_pile`, preset (b), bottom removed at t = 0) run by
# both engines, recording every millisecond, with the contacts (`record=(..., "contacts")`):
# ED records its collisions, CD every contact impulse of its steps (lasting contacts too),
# which gives each engine's force network.

# %%
N = 120 if SMOKE else scenes.PAPER_N
T_END = 0.004 if SMOKE else 0.05
scene, params, state = scenes.falling_pile("b", n=N)
# ED converged in tc, as `jaxgran crosscheck` takes it: its default 1e-5 s is a regularisation
# that moves the fall by millimetres (docs/accuracy.md, "The ED reference")
f_ed, rec_ed = ed.simulate(scene, params, state, T_END, tc=accuracy.REFERENCE_TC,
                           record=paper.RECORD + ("contacts",), every=1e-3)
print(f"ED: {rec_ed['info']['n_collisions']} collisions in {rec_ed['info']['wall_time_s']:.1f} s")
f_cd, rec_cd = jg.simulate(scene, params, state, jg.Solver.preset("paper"), T_END,
                           record=paper.RECORD + ("contacts",),
                           every=1e-3, progress=not SMOKE)
print(f"CD: max overlap {rec_cd['info']['max_overlap']:.2e} m")

# %%
table = paper.compare(rec_cd, rec_ed, scene, times=(T_END / 2,))
for key in ("com_z_max_diff", "fall_cd", "fall_ed", "wall_impulse_cd", "wall_impulse_ed", "transfer_cd",
            "transfer_ed"):
    print(f"{key:16s} {table[key]:.4g}")

axes = plotting.new_axes(figsize=(10, 3.6), ncols=2)
for rec, name in ((rec_ed, "ED"), (rec_cd, "CD")):
    com = observables.centre_of_mass(rec, scene)
    axes[0].plot(com["t"] * 1e3, (com["z"] - com["z"][0]) * 1e3, label=name)
    rate = observables.momentum_transfer_rate(rec, scene).mean(axis=1)
    axes[1].plot(rec["t"][1:] * 1e3, rate, label=name)
t = rec_ed["t"]
axes[0].plot(t * 1e3, -0.5 * 9.81 * (t - t[0]) ** 2 * 1e3, "k:", label="free fall")
axes[0].set_xlabel("t (ms)")
axes[0].set_ylabel("centre-of-mass drop (mm)")
axes[1].set_xlabel("t (ms)")
axes[1].set_ylabel("momentum transfer rate (particle weights)")
for a in axes:
    a.legend(fontsize=8)
plotting.show(axes, "pile_cd_vs_ed")

# %% [markdown]
# Both piles lag behind free fall: the wall friction brakes them.  The CD pile carries its
# contacts as lasting, simultaneous impulses; in ED the same load travels as chains of
# binary collisions, which the TC model (`tc`) makes elastic when they follow each other
# closer than `tc`.  The momentum transfer rate (impulse per time, in particle weights)
# compares the two without counting collisions, which the engines define differently.
#
# ## 4. Force network and coordination (the last millisecond)
#
# ED's network is its collisions; CD's holds every contact that carried an impulse,
# the lasting ones included (the weight a resting contact carries is in CD's record, and
# in ED's only where ED carries it by collisions: docs/outputs.md).

# %%
k = len(rec_ed["t"]) - 1
ax = plotting.force_chains(scene, rec_ed, k)
plotting.show(ax, "force_chains_ed")
z = analysis.coordination(rec_ed, scene, k)
print(f"ED collision partners per sphere in the last ms: Z = {z['Z']:.2f}, without rattlers "
      f"{z['Z_no_rattlers']:.2f} ({int(z['rattlers'].sum())} rattlers)")
plotting.show(plotting.force_chains(scene, rec_cd, k), "force_chains_cd")
z = analysis.coordination(rec_cd, scene, k)
print(f"CD contacts per sphere in the last ms: Z = {z['Z']:.2f}, without rattlers "
      f"{z['Z_no_rattlers']:.2f} ({int(z['rattlers'].sum())} rattlers)")

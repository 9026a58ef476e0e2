"""Contact updates per second of the colour-batched JAX Gauss-Seidel sweep, against a
plain sequential Gauss-Seidel compiled with numba over the same contacts and targets.

Contact updates per second = (contacts in the step's solve: valid slots, a pair counted
once, plus wall contacts) / time of one sweep, the sweep timed as (t(20 sweeps) - t(1)) / 19.
Two states of the paper's scene: a settled pile (lattice closed up, at rest: every
candidate pair is a lasting contact) and the paper's start (random velocities: most
candidate pairs approach or separate too fast to take part in a step's solve).

    python benchmarks/bench_step.py [--quick] [--x64] [--n 1562]

It times the jaxgran of the checkout it sits in (not an installed copy elsewhere), so
that two worktrees can be compared.
"""

from __future__ import annotations

import functools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax
import jax.numpy as jnp
import numba
import numpy as np

import jaxgran as jg  # noqa: E402 (after the path set-up above)
from jaxgran import _native, _solver
from jaxgran._solver import compensated
from jaxgran._step import advance as _step, free_velocities, prepare_contacts, resting_speed, start_velocities

from harness import best_times, compiled, setup
from problems import paper_scene


def prepare(scene, params, state, solver):
    """The solver's input at the start of one step, from the step's own stages
    (``jaxgran._step.prepare_contacts`` and ``start_velocities``): (v0, w0, pairs,
    walls, warm) with the warm start applied to v0, w0, the free velocities (before it),
    which the library's loop takes, and the step's neighbour list (its own input)."""
    friction = True
    prep = prepare_contacts(scene, params, state, solver, friction)
    v0, w0 = start_velocities(scene, state, solver, friction, prep)
    return v0, w0, prep.pairs, prep.walls, prep.warm, free_velocities(scene, state, solver), prep.cache


def contact_list(pairs, walls, warm, params):
    """Flatten the slots into one sequential list in the JAX sweep's order (walls, then
    colours; a pair once, from its lower-index particle a, whose slot's normal points from
    b into a and whose impulse acts on a).  b = -1 for a wall."""
    rows = []
    for c, (pn, pt), is_pair, mu in ((walls, warm[2:], False, params.mu_wall), (pairs, warm[:2], True, params.mu)):
        i_all = np.arange(c.valid.shape[1])[None, :]
        sel = np.asarray(c.valid) & ((i_all < np.asarray(c.partner)) if is_pair else True)
        k, i = np.nonzero(sel)                     # row-major: wall/colour first, then particle
        f = lambda a: np.asarray(a)[k, i]
        rows.append(dict(a=i, b=f(c.partner) if is_pair else np.full_like(i, -1),
                         nx=np.asarray(c.n)[k, i, 0], ny=np.asarray(c.n)[k, i, 1], ra=f(c.r), rb=f(c.r_other),
                         inv_mn=f(c.inv_mn), inv_mt=f(c.inv_mt), tn=f(c.target_n), tt=f(c.target_t),
                         mu=np.full(len(i), float(mu)), pn=f(pn), pt=f(pt), slot=(k, i)))
    out = {key: np.concatenate([r[key] for r in rows]) for key in rows[0] if key != "slot"}
    return out, [r["slot"] for r in rows]


@numba.njit(cache=True)
def numba_gs(sweeps, a, b, nx, ny, ra, rb, inv_mn, inv_mt, tn, tt, mu, pn, pt, vx, vy, om, inv_m, inv_i):
    """Sequential projected Gauss-Seidel, one contact at a time (in place)."""
    zero = np.zeros(1, pn.dtype)[0]  # typed 0: no float64 promotion in float32 runs
    for _ in range(sweeps):
        for k in range(a.shape[0]):
            i, j = a[k], b[k]
            tx, ty = -ny[k], nx[k]
            if j >= 0:
                dvx, dvy, spin = vx[i] - vx[j], vy[i] - vy[j], ra[k] * om[i] + rb[k] * om[j]
            else:
                dvx, dvy, spin = vx[i], vy[i], ra[k] * om[i]
            un = dvx * nx[k] + dvy * ny[k]
            ut = dvx * tx + dvy * ty - spin
            pn_new = max(zero, pn[k] + (tn[k] - un) / inv_mn[k])
            bound = mu[k] * pn_new
            pt_new = min(max(pt[k] + (tt[k] - ut) / inv_mt[k], -bound), bound)
            dpn, dpt = pn_new - pn[k], pt_new - pt[k]
            px, py = dpn * nx[k] + dpt * tx, dpn * ny[k] + dpt * ty
            vx[i] += px * inv_m[i]
            vy[i] += py * inv_m[i]
            om[i] -= ra[k] * dpt * inv_i[i]
            if j >= 0:
                vx[j] -= px * inv_m[j]
                vy[j] -= py * inv_m[j]
                om[j] -= rb[k] * dpt * inv_i[j]
            pn[k], pt[k] = pn_new, pt_new


def run_numba(cl, v0, w0, inv_m, inv_i, sweeps):
    pn, pt = cl["pn"].copy(), cl["pt"].copy()
    vx, vy, om = v0[:, 0].copy(), v0[:, 1].copy(), w0.copy()
    numba_gs(sweeps, cl["a"], cl["b"], cl["nx"], cl["ny"], cl["ra"], cl["rb"], cl["inv_mn"], cl["inv_mt"],
             cl["tn"], cl["tt"], cl["mu"], pn, pt, vx, vy, om, inv_m, inv_i)
    return pn, pt


def bench(label, n, v_rms, delta, quick):
    scene, params, state = paper_scene(n, v_rms=v_rms, delta=delta)
    solver = jg.Solver(dt=1e-5, sweeps=20)
    state = jg.init_contacts(scene, state, solver)
    step_exe, c_step, _ = compiled(lambda sc, p, st: _step(sc, p, st, solver, True, ())[:2], scene, params, state)
    for _ in range(20):                                     # contacts exist, warm start built
        state, info = step_exe(scene, params, state)
    cache = state.contacts
    print(f"\n== {label}: N = {n}, a = d(1 + {delta}), v_rms = {v_rms} m/s, walls {scene.walls.present()}, dt = {solver.dt:g} s, "
          f"sweeps = {solver.sweeps}, preset (b), after 20 steps")

    v0, w0, pairs, walls, warm, v_free, step_cache = prepare(scene, params, state, solver)
    n_pairs = int(jnp.sum(pairs.valid)) // 2
    n_walls = int(jnp.sum(walls.valid))
    nc = n_pairs + n_walls
    n_cand = int(jnp.sum(cache.partner < n)) // 2
    used = int(jnp.max(jnp.where(cache.partner < n, jnp.arange(cache.max_colors)[:, None], -1))) + 1
    slots_per_sweep = (cache.max_colors + walls.gap.shape[0]) * n
    print(f"contacts in this step's solve (slot valid): {n_pairs} pairs + {n_walls} wall = {nc}; "
          f"candidate pairs in the cache: {n_cand}; carrying impulse: {int(info['n_contacts'])}")
    print(f"colours used: {used}, allocated: {cache.max_colors} (slots per sweep: "
          f"{cache.max_colors} x {n} pair + {walls.gap.shape[0]} x {n} wall = {slots_per_sweep}, "
          f"{slots_per_sweep / max(nc, 1):.1f} per contact); max_neighbors {cache.max_neighbors}, "
          f"max_per_cell {cache.max_per_cell}")

    # --- JAX: the sweeps alone, and the whole step
    def gs(sweeps):
        return functools.partial(_solver.gauss_seidel, q=scene.q, sweeps=sweeps, tol=0.0, friction=True,
                                 relax=solver.overlap_relax, dt=solver.dt)
    gs_args = (v0, w0, pairs, walls, warm, params, scene.mass, scene.radius)
    (gs1, c1, _), (gs20, c20, _) = compiled(gs(1), *gs_args), compiled(gs(20), *gs_args)

    # --- the library's compiled loop (Solver(kernel="numba")): the same sweeps, called by XLA,
    # from the free velocities (it applies the warm start itself, and takes the impacts' shift)
    def gsk(sweeps):
        return functools.partial(_native.gauss_seidel_at, q=scene.q, sweeps=sweeps, tol=0.0, friction=True,
                                 relax=solver.overlap_relax, dt=solver.dt, v_rest=resting_speed(scene, solver))
    c = step_cache
    k_args = (v_free, state.omega, c.partner, state.x, c.x_lo if compensated(state.x) else None, state.v, walls,
              (c.pn, c.pt) + warm[2:], params, scene.mass, scene.radius)
    (k1, _, _), (k20, _, _) = compiled(gsk(1), *k_args), compiled(gsk(20), *k_args)

    # --- numba: sequential GS over the same contacts, same order, same targets
    cl, slots = contact_list(pairs, walls, warm, params)
    dtype = np.asarray(v0).dtype
    inv_m = (1 / np.asarray(scene.mass)).astype(dtype)
    inv_i = (inv_m / (scene.q * np.asarray(scene.radius) ** 2)).astype(dtype)
    cl = {k: (v.astype(dtype) if v.dtype.kind == "f" else v.astype(np.int64)) for k, v in cl.items()}
    v0n, w0n = np.asarray(v0), np.asarray(w0)
    run_numba(cl, v0n, w0n, inv_m, inv_i, 1)               # numba compile

    nb = (cl, v0n, w0n, inv_m, inv_i)
    t1, t20, t_step, n1, n20, tk1, tk20 = best_times(
        [(gs1, gs_args), (gs20, gs_args), (step_exe, (scene, params, state)), (run_numba, nb + (1,)),
         (run_numba, nb + (20,)), (k1, k_args), (k20, k_args)], rounds=3 if quick else 7, repeats=3)
    t_sweep, n_sweep = (t20 - t1) / 19, (n20 - n1) / 19
    print(f"\nJAX  compile: gauss_seidel {c1:.2f} s (1 sweep) / {c20:.2f} s (20), step {c_step:.2f} s")
    print(f"JAX  gauss_seidel: 1 sweep {1e3 * t1:.3f} ms, 20 sweeps {1e3 * t20:.3f} ms "
          f"-> {1e6 * t_sweep:.1f} us/sweep ({1e9 * t_sweep / slots_per_sweep:.1f} ns per slot, filled or not)")
    print(f"JAX  full step (20 sweeps): {1e3 * t_step:.3f} ms; the sweeps are {100 * 20 * t_sweep / t_step:.0f}% of it")
    print(f"numba sequential GS: 1 sweep {1e6 * n1:.1f} us, 20 sweeps {1e6 * n20:.1f} us "
          f"-> {1e6 * n_sweep:.2f} us/sweep ({1e9 * n_sweep / nc:.1f} ns per contact)")

    r_jax, r_nb = nc / t_sweep, nc / n_sweep
    print(f"\ncontact updates per second: JAX {r_jax:.3e}, numba {r_nb:.3e}, JAX/numba = {r_jax / r_nb:.3f} "
          f"(goal >= 0.5: {'met' if r_jax >= 0.5 * r_nb else 'NOT met'})")
    print(f"  (whole step: {nc * solver.sweeps / t_step:.3e} contact updates per second)")
    k_sweep = (tk20 - tk1) / 19
    print(f"Solver(kernel='numba'): 1 sweep {1e6 * tk1:.1f} us (listing included), 20 sweeps {1e6 * tk20:.1f} us "
          f"-> {1e6 * k_sweep:.2f} us/sweep; contact updates per second {nc / k_sweep:.3e}, "
          f"kernel/numba = {n_sweep / k_sweep:.3f}")

    # --- same solution?
    for s in (1, 200):
        pn, pt, wall_pn, wall_pt = jax.jit(gs(s))(*gs_args).impulses
        jn = np.concatenate([np.asarray(wall_pn)[slots[0]], np.asarray(pn)[slots[1]]])
        jt = np.concatenate([np.asarray(wall_pt)[slots[0]], np.asarray(pt)[slots[1]]])
        bn, bt = run_numba(cl, v0n, w0n, inv_m, inv_i, s)
        en = np.max(np.abs(jn - bn)) / np.max(np.abs(bn))
        et = np.max(np.abs(jt - bt)) / np.max(np.abs(bn))
        print(f"same solution after {s:3d} sweeps: max |P_jax - P_numba| / max P_n: normal {en:.1e}, "
              f"tangential {et:.1e}")


def main():
    args = setup(__doc__.splitlines()[0], lambda ap: ap.add_argument("--n", type=int, default=1562))
    n = 400 if args.quick and args.n == 1562 else args.n
    print(f"jaxgran from {os.path.dirname(os.path.abspath(jg.__file__))}")
    bench("settled pile: the paper's lattice closed up and at rest (all contacts in the solve, loaded)",
          n, 0.0, 0.0, args.quick)
    if not args.quick:
        bench("the paper's start (random velocities: fast pairs sit out the solve)", n, 0.05, 0.01, args.quick)


if __name__ == "__main__":
    main()

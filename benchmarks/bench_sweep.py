"""Benchmark of batched sweeps on the paper's falling pile (1562 spheres, preset (b)).

Throughput = simulated seconds x members per second of wall time, of

  * ``jaxgran.sweep`` at B = 16 (and 64): a (mu_w, eps) grid as one program over every
    JAX CPU device (``--cpu-devices``, default one per core), each device running its
    members one after another (``batching="map"``, the default on CPUs), and vmapped,
    timed on its second call (the first compiles; its time is printed apart);
  * the same B runs by ``jaxgran.simulate`` one after another (compiled once: the
    parameters are traced; one device), and their ratio (goal: sweep >= 3x the loop);
  * 16 sequential pymunk runs, when pymunk is installed (its contact law differs:
    no tangential restitution, beta0 fixed at 0; goal: sweep >= 5x pymunk);
  * ``jaxgran.ed.sweep`` of 16 members in the default process pool against 16
    sequential ``jaxgran.ed.simulate`` runs (goal: about the number of cores).

Memory per member: the bytes of one member's state and contact cache, and the peak
resident memory of the process after each stage (``ru_maxrss``).

    python benchmarks/bench_sweep.py [--quick] [--x64] [--steps 200] [--b 16 64] [--ed-t-end 0.02]
                                    [--cpu-devices N] [--batching map vmap]
"""

from __future__ import annotations

import os
import resource
import time

import jax
import numpy as np

import jaxgran as jg
from jaxgran import ed, scenes

from harness import setup


def _rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _grid(params, b):
    k = int(round(np.sqrt(b)))
    mus = np.linspace(0.1, 1.0, k)
    epss = np.linspace(0.8, 0.95, b // k)
    return jg.grid(base=params, mu_wall=mus.tolist(), eps=epss.tolist())


def bench_cd(scene, params, state, solver, steps, b, batching):
    t_end = steps * solver.dt
    grid = _grid(params, b)
    t0 = time.perf_counter()
    jg.sweep(scene, grid, state, solver, t_end, observe="com", progress=False, chunk_steps=steps, batching=batching)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jg.sweep(scene, grid, state, solver, t_end, observe="com", progress=False, chunk_steps=steps,
                   batching=batching)
    batch = time.perf_counter() - t0
    rss_batch = _rss_mib()
    p = grid[0]
    member = lambda i: jg.Params(**{f: float(np.asarray(getattr(p, f))[i]) for f in
                                    ("eps", "mu", "beta0", "eps_wall", "mu_wall", "beta0_wall")})
    jg.simulate(scene, member(0), state, solver, t_end, record=(), progress=False, chunk_steps=steps)   # compile
    t0 = time.perf_counter()
    for i in range(res.size):
        jg.simulate(scene, member(i), state, solver, t_end, record=(), progress=False, chunk_steps=steps)
    loop = time.perf_counter() - t0
    cache = jg.init_contacts(scene, state, solver).contacts
    per_member = sum(np.asarray(a).nbytes for a in jax.tree_util.tree_leaves((state.x, state.v, state.omega, cache)))
    return dict(b=res.size, first=first, batch=batch, loop=loop, sim=t_end, rss=rss_batch, bytes=per_member)


def bench_pymunk(scene, params, state, steps, dt, runs=16):
    try:
        import pymunk
    except ImportError:
        return None
    x, r = np.asarray(state.x, float), np.asarray(scene.radius, float)
    m = np.asarray(scene.mass, float)
    t0 = time.perf_counter()
    for _ in range(runs):
        space = pymunk.Space()
        space.gravity = (0.0, -9.81)
        w = scene.walls
        for xw in (w.left, w.right):
            seg = pymunk.Segment(space.static_body, (xw, -1.0), (xw, 1.0), 0.0)
            seg.elasticity, seg.friction = float(params.eps_wall), float(params.mu_wall)
            space.add(seg)
        for i in range(len(r)):
            body = pymunk.Body(m[i], pymunk.moment_for_circle(m[i], 0, r[i]))
            body.position = tuple(x[i])
            shape = pymunk.Circle(body, r[i])
            shape.elasticity, shape.friction = float(params.eps), float(params.mu)
            space.add(body, shape)
        for _ in range(steps):
            space.step(dt)
    return time.perf_counter() - t0


def bench_ed(scene, params, state, t_end, runs=16):
    import concurrent.futures
    import multiprocessing
    grid = jg.grid(base=params, eps=np.linspace(0.8, 0.95, runs).tolist())
    ed.simulate(scene, params, state, 1e-3, record=(), progress=False)       # load numba's kernels here
    t0 = time.perf_counter()
    ed.sweep(scene, grid, state, t_end, observe="com", progress=False)
    cold = time.perf_counter() - t0
    workers = os.cpu_count() or 1
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        warm_grid = jg.grid(base=params, eps=[0.9] * workers)                 # each worker imports and loads once
        ed.sweep(scene, warm_grid, state, 1e-3, observe="com", progress=False, executor=ex)
        t0 = time.perf_counter()
        ed.sweep(scene, grid, state, t_end, observe="com", progress=False, executor=ex)
        pool = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(runs):
        ed.simulate(scene, jg.sweeps.member_params(grid[0], i), state, t_end, record=(), progress=False)
    seq = time.perf_counter() - t0
    return dict(pool=pool, cold=cold, seq=seq, sim=t_end, runs=runs)


def main():
    def extra(ap):
        ap.add_argument("--steps", type=int, default=None, help="CD steps of 1e-5 s (default 200; --quick: 20)")
        ap.add_argument("--b", type=int, nargs="+", default=None, help="batch sizes (default 16 64; --quick: 16)")
        ap.add_argument("--ed-t-end", type=float, default=None, help="ED run length, s (default 0.02; --quick 0.005)")
        ap.add_argument("--n", type=int, default=scenes.PAPER_N, help="spheres (default: the paper's 1562)")
        ap.add_argument("--ed-only", action="store_true", help="only the ED part")
        ap.add_argument("--batching", nargs="+", default=["map", "vmap"], choices=["map", "vmap"],
                        help="how sweep runs the members (default: both, map first)")
    args = setup(__doc__.splitlines()[0], extra, cpu_devices=True)
    steps = args.steps or (20 if args.quick else 200)
    sizes = args.b or ([16] if args.quick else [16, 64])
    ed_t = args.ed_t_end or (0.005 if args.quick else 0.02)
    scene, params, state = scenes.falling_pile("b", n=args.n)
    solver = jg.Solver(dt=1e-5)
    print(f"pile: {args.n} spheres, preset (b), CD {steps} steps of {solver.dt:g} s; ED {ed_t:g} s; "
          f"{os.cpu_count()} CPU cores, {jax.device_count()} JAX device(s)")
    print(f"{'B':>4} {'batching':>8} {'sweep s':>9} {'(1st, compiles)':>16} {'loop s':>8} {'sweep thr':>10} {'loop thr':>9} "
          f"{'sweep/loop':>10} {'peak RSS MiB':>13}")
    rows = []
    for b, mode in [(b, m) for b in ([] if args.ed_only else sizes) for m in args.batching]:
        r = bench_cd(scene, params, state, solver, steps, b, mode)
        thr_s, thr_l = r["sim"] * r["b"] / r["batch"], r["sim"] * r["b"] / r["loop"]
        rows.append(r)
        print(f"{r['b']:>4} {mode:>8} {r['batch']:>9.2f} {r['first']:>16.2f} {r['loop']:>8.2f} {thr_s:>10.2e} "
              f"{thr_l:>9.2e} {thr_s / thr_l:>10.2f} {r['rss']:>13.0f}")
    if rows:
        print(f"state + contact cache per member: {rows[0]['bytes'] / 2**20:.2f} MiB "
              "(throughput in simulated s x members per wall s)")
    t_py = None if args.ed_only else bench_pymunk(scene, params, state, steps, solver.dt)
    if args.ed_only:
        pass
    elif t_py is None:
        print("pymunk: not installed (pip install pymunk to compare; its law has beta0 fixed at 0)")
    else:
        thr_py = steps * solver.dt * 16 / t_py
        thr_s = rows[0]["sim"] * rows[0]["b"] / rows[0]["batch"]
        print(f"pymunk, 16 sequential runs: {t_py:.2f} s, throughput {thr_py:.2e}; sweep/pymunk {thr_s / thr_py:.2f} "
              "(pymunk's law differs: beta0 fixed at 0)")
    e = bench_ed(scene, params, state, ed_t)
    print(f"ED, {e['runs']} members of {e['sim']:g} s, {os.cpu_count()} workers: ed.sweep {e['cold']:.2f} s "
          f"with its default pool (started, jax imported, numba loaded in each worker), {e['pool']:.2f} s in a "
          f"started pool; sequential {e['seq']:.2f} s; ratio sequential / sweep {e['seq'] / e['cold']:.2f} "
          f"(default pool), {e['seq'] / e['pool']:.2f} (started pool; goal ~ the number of cores)")
    print(f"peak RSS at the end: {_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()

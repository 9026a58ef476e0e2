"""What a CD run of the paper's scene costs, against the event-driven engine and
against itself run one member at a time -- all in one process.

    python benchmarks/bench_paper.py [--quick] [--x64] [--write-readme]

1. the paper's fall (preset b, relaxed pile, 0.1 s) at dt = 2e-5 s, 20 sweeps:
   wall time with compilation apart, and ``jaxgran.ed.simulate`` on the same
   state, at ED's default tc and at the accuracy chart's converged tc (matched
   accuracy), and the "paper" preset against both; the work per chunk (contacts, particles
   swept per step, capacity) beside its wall time;
2. ``jax.vmap`` of ``rollout`` over B (mu, eps) sets against the same runs one
   after another (throughput ratio), and whether the members equal their single
   runs (the loop with the default solve over the particles taking part, the batch
   dense, ``Solver(compact=1.0)``: under ``vmap`` its ``cond`` would run both branches);
3. ``jax.grad`` of a scalar of a rollout against the forward run (N = 400, and the
   paper's own pile of 1562), forward mode (``jax.jvp``, one tangent) against it too,
   and the compiled temporary memory of the gradient for 10^2, 10^3, 10^4 steps;
4. ``tol`` that leaves about 3 sweeps per step under a cap of 100, against a fixed
   3-sweep step;
5. the settled pile's sweep against a sequential numba Gauss-Seidel
   (``bench_step.py``).
``--write-readme`` writes the table into ``benchmarks/README.md`` (between
``<!-- bench_paper:begin -->`` and ``<!-- bench_paper:end -->``).
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgran as jg  # noqa: E402
import jaxgran.ed  # noqa: E402
from jaxgran import _active, _native  # noqa: E402
from jaxgran.scenes import falling_pile  # noqa: E402

from harness import best_times, setup  # noqa: E402

ROWS = []


def row(what, value, note=""):
    ROWS.append((what, value, note))
    print(f"  {what}: {value}  {note}", flush=True)


def timed(f, *a, repeat=1, **kw):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f(*a, **kw)
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t)
    return best, out


def work_by_chunk(scene, params, state, solver, t_end, chunks=10):
    """Print the work beside the cost, chunk by chunk: the contacts carrying an impulse at
    the chunk's end, the particles the sweeps ran over per step (the xla kernel's small
    system, or N when solved dense; the numba kernel's particles with a listed candidate)
    and the wall time per step; returns the capacity (N for the numba kernel)."""
    n = int(round(t_end / solver.dt)) // chunks
    # the xla kernel's small system has a capacity; the numba loop lists every candidate
    k = _active.capacity(solver.compact, scene.n, solver.sweeps) if jaxgran_kernel(solver) == "xla" else scene.n
    run = jax.jit(lambda s: jg.rollout(scene, params, s, solver, n))
    st = jg.init_contacts(scene, state, solver)
    jax.block_until_ready(run(st))                                   # compile
    print(f"  work by chunk of {n} steps ({jaxgran_kernel(solver)} kernel, capacity {k} of {scene.n} particles; "
          f"swept: particles in the solve, with the numba kernel those with a listed candidate):")
    print(f"  {'t end (ms)':>10} {'contacts':>9} {'swept/step':>11} {'ms/step':>8}")
    for c in range(chunks):
        t0 = time.perf_counter()
        out, _, info = jax.block_until_ready(run(st))
        if int(info["overflow"]):            # regrow from the chunk's start (new shapes: jit retraces), redo
            st = jg.init_contacts(scene, st.replace(contacts=None), solver)
            out, _, info = jax.block_until_ready(run(st))
        wall = time.perf_counter() - t0
        st = out
        print(f"  {float(st.t) * 1e3:>10.1f} {int(info['n_contacts']):>9d} {float(info['mean_swept']):>11.0f} "
              f"{wall / n * 1e3:>8.2f}", flush=True)
    return k


def jaxgran_kernel(solver):
    return _native.kernel_for(solver)


def fall(args):
    print("\n1. the paper's fall (preset b, relaxed pile)")
    t_end = 0.02 if args.quick else 0.1
    scene, params, state = falling_pile("b")
    solver = jg.Solver(dt=2e-5, sweeps=20)
    from jaxgran.accuracy import REFERENCE_TC
    ed_run = lambda **kw: jg.ed.simulate(scene, params, state, t_end, record=("states",), **kw)
    cd_run = lambda: jg.simulate(scene, params, state, solver, t_end, record=("states",), progress=False)
    fin_ed, rec_ed = ed_run()
    v_ed = float(np.mean(np.asarray(fin_ed.v)[:, 1]))
    # a first run compiles (and sizes the buffers); then CD and ED, the default and the
    # converged one, in interleaved rounds, so that the shared machine's load swings hit
    # them alike (best of each)
    t0 = time.perf_counter()
    fin, rec = cd_run()
    first = time.perf_counter() - t0
    t_cd, t_ed, t_ref = best_times([(cd_run, ()), (ed_run, ()), (lambda: ed_run(tc=REFERENCE_TC), ())], rounds=3)
    v_cd = float(np.mean(np.asarray(fin.v)[:, 1]))
    info = rec["info"]
    row(f"fall {t_end} s, ED", f"{t_ed:.2f} s", f"v_cm {v_ed:.3f} m/s")
    row(f"fall {t_end} s, CD dt 2e-5 20 sweeps ({jaxgran_kernel(solver)} kernel)", f"{t_cd:.2f} s",
        f"v_cm {v_cd:.3f} m/s; first call {first:.1f} s (compilation {first - t_cd:.1f} s)")
    row("CD / ED time", f"{t_cd / t_ed:.1f}x", "goal <= 10x, stretch <= 3x")
    # the vectorised colour passes (Solver(kernel="xla")): over the particles taking part
    # (the default before session 13) and over every slot (before session 11)
    xla_runs = {}
    for label, sv in (("xla kernel, compact", solver.replace(kernel="xla")),
                      ("xla kernel, dense", solver.replace(kernel="xla", compact=1.0))):
        jg.simulate(scene, params, state, sv, t_end, record=("states",))
        t_x, (fin_x, _) = timed(jg.simulate, scene, params, state, sv, t_end, record=("states",))
        xla_runs[label] = t_x
        row(f"fall {t_end} s, CD {label} (Solver(kernel='xla'{', compact=1.0' if 'dense' in label else ''}))",
            f"{t_x:.2f} s", f"v_cm {float(np.mean(np.asarray(fin_x.v)[:, 1])):.3f} m/s; {t_x / t_ed:.1f}x ED; "
            f"the default kernel ({jaxgran_kernel(solver)}) is {t_x / t_cd:.2f}x faster")
    k = work_by_chunk(scene, params, state, solver, t_end)
    n_slots = int(fin.contacts.partner.size) + len(scene.walls.present()) * scene.n
    row("CD work per sweep", f"{n_slots} slots dense", f"particles swept per step {info['mean_swept']:.0f} of "
        f"{scene.n} (capacity {k}); mean sweeps {info['mean_sweeps']:.1f}; per chunk: printed above")
    # At matched accuracy: ED converged in its TC model (the accuracy chart's reference,
    # docs/accuracy.md: ED's default tc = 1e-5 s moves the fall by more than a seed
    # spread), against CD at 20 sweeps and at the "paper" preset (5 sweeps, within ED's
    # spread on the chart).
    fin_r, _ = ed_run(tc=REFERENCE_TC)
    row(f"fall {t_end} s, ED tc {REFERENCE_TC:.0e} s (converged; the accuracy chart's reference)",
        f"{t_ref:.2f} s", f"v_cm {float(np.mean(np.asarray(fin_r.v)[:, 1])):.3f} m/s")
    row("CD 20 sweeps / ED converged", f"{t_cd / t_ref:.1f}x", "goal <= 10x, stretch <= 3x")
    paper = jg.Solver.preset("paper")
    jg.simulate(scene, params, state, paper, t_end, record=("states",))
    t_pp, (fin_p, _) = timed(jg.simulate, scene, params, state, paper, t_end, record=("states",))
    row(f"fall {t_end} s, CD preset 'paper' (dt {paper.dt:.0e}, {paper.sweeps} sweeps)", f"{t_pp:.2f} s",
        f"v_cm {float(np.mean(np.asarray(fin_p.v)[:, 1])):.3f} m/s; {t_pp / t_ref:.1f}x ED converged, "
        f"{t_pp / t_ed:.1f}x ED at its default tc")
    tol_solver = solver.replace(tol=1e-5, sweeps=20)
    jg.simulate(scene, params, state, tol_solver, t_end, record=("states",))
    t_tol, (fin_t, rec_t) = timed(jg.simulate, scene, params, state, tol_solver, t_end, record=("states",))
    row(f"fall, CD tol {tol_solver.tol:.1e} m/s cap 20", f"{t_tol:.2f} s",
        f"{rec_t['info']['mean_sweeps']:.1f} sweeps/step; v_cm {float(np.mean(np.asarray(fin_t.v)[:, 1])):.3f}; "
        f"{t_tol / t_ed:.1f}x ED")


def batch(args):
    print("\n2. vmap over (mu, eps) against a loop")
    scene, params, state = falling_pile("b")
    solver = jg.Solver(dt=2e-5, sweeps=20)
    n_steps = 50 if args.quick else 200
    for b in ((4,) if args.quick else (16, 64)):
        mus = jnp.linspace(0.1, 0.9, b)
        epss = jnp.linspace(0.8, 0.98, b)
        dtype = jnp.asarray(state.x).dtype
        batch_params = jg.Params(eps=epss.astype(dtype), mu=mus.astype(dtype), beta0=jnp.full(b, 0.2, dtype))
        states = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a), (b,) + jnp.shape(a)), state)
        states = jg.init_contacts(scene, states, solver)
        one = jax.tree_util.tree_map(lambda a: a[0], states)
        # each at its best: a vmapped cond runs both branches, so the batch solves dense
        run = jax.jit(lambda p, s: jg.rollout(scene, p, s, solver, n_steps)[0].x)
        vsolver = solver.replace(compact=1.0)
        vrun = jax.jit(jax.vmap(lambda p, s: jg.rollout(scene, p, s, vsolver, n_steps)[0].x))
        members = [jax.tree_util.tree_map(lambda a: a[i], batch_params) for i in range(b)]
        run(members[0], one).block_until_ready()
        vrun(batch_params, states).block_until_ready()
        t_loop, singles = timed(lambda: [run(m, one) for m in members])
        t_vmap, xs = timed(vrun, batch_params, states)
        same = max(float(jnp.max(jnp.abs(xs[i] - singles[i]))) for i in range(b))
        row(f"vmap B={b}, {n_steps} steps", f"{t_loop / t_vmap:.2f}x the loop's throughput",
            f"loop {t_loop:.2f} s, vmap {t_vmap:.2f} s; members vs single runs: max abs(dx) = {same:.1e} m")


def pile_loss(scene, params, state, solver):
    """(loss(mu_wall, n, every): the mean height after n steps, params in the state's dtype)."""
    dtype = jnp.asarray(state.x).dtype
    p0 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), params)

    def loss(mu_wall, n, every):
        fin, _, _ = jg.rollout(scene, p0.replace(mu_wall=mu_wall), state, solver, n, every=every)
        return jnp.mean(fin.x[:, 1])
    return loss, p0


def forward_and_grad(loss, p0, n_steps, rounds):
    """Best wall times (forward, gradient, forward-mode derivative) of ``loss`` over
    ``n_steps``, compiled first."""
    fwd = jax.jit(lambda m: loss(m, n_steps, 50))
    g = jax.jit(jax.grad(lambda m: loss(m, n_steps, 50)))
    jvp = jax.jit(lambda m: jax.jvp(lambda m_: loss(m_, n_steps, 50), (m,), (jnp.ones_like(m),)))
    for f in (fwd, g, jvp):
        jax.block_until_ready(f(p0.mu_wall))
    return best_times([(fwd, (p0.mu_wall,)), (g, (p0.mu_wall,)), (jvp, (p0.mu_wall,))], rounds=rounds)


def grad(args):
    print("\n3. grad through a rollout")
    scene, params, state = falling_pile("b", n=400)
    solver = jg.Solver(dt=2e-5, sweeps=20)
    state = jg.init_contacts(scene, state, solver)
    n_steps = 100 if args.quick else 1000
    loss, p0 = pile_loss(scene, params, state, solver)
    t_f, t_g, t_j = forward_and_grad(loss, p0, n_steps, rounds=5)
    row(f"grad / forward, {n_steps} steps (N = 400)", f"{t_g / t_f:.2f}x",
        f"forward {t_f:.2f} s ({jaxgran_kernel(solver)} kernel), grad {t_g:.2f} s "
        f"({'its reverse sweeps' if jaxgran_kernel(solver) == 'numba' else 'the vectorised sweeps reversed'})")
    row(f"forward mode (jvp, one tangent) / forward, {n_steps} steps (N = 400)", f"{t_j / t_f:.2f}x",
        f"jvp {t_j:.2f} s ({'its tangent sweeps' if jaxgran_kernel(solver) == 'numba' else 'the vectorised JVP'})")
    if not args.quick:
        # the paper's own pile: more contacts per particle, so the sweeps weigh more
        scene_p, params_p, state_p = falling_pile("b")
        state_p = jg.init_contacts(scene_p, state_p, solver)
        t_fp, t_gp, t_jp = forward_and_grad(*pile_loss(scene_p, params_p, state_p, solver), n_steps, rounds=3)
        row(f"grad / forward, {n_steps} steps (the paper's pile, N = 1562)", f"{t_gp / t_fp:.2f}x",
            f"forward {t_fp:.2f} s, grad {t_gp:.2f} s")
        row(f"forward mode (jvp, one tangent) / forward, {n_steps} steps (N = 1562)", f"{t_jp / t_fp:.2f}x",
            f"jvp {t_jp:.2f} s")
    if jaxgran_kernel(solver) != "xla":
        xsolver = solver.replace(kernel="xla")
        fwd_x = jax.jit(lambda m: jnp.mean(jg.rollout(scene, p0.replace(mu_wall=m), state, xsolver, n_steps,
                                                      every=50)[0].x[:, 1]))
        fwd_x(p0.mu_wall).block_until_ready()
        t_fx, _ = timed(fwd_x, p0.mu_wall, repeat=2)
        row(f"grad / forward with kernel='xla', {n_steps} steps", f"{t_g / t_fx:.2f}x", f"forward {t_fx:.2f} s")
    for n in ((100, 1000) if args.quick else (100, 1000, 10000)):
        every = max(1, int(round(np.sqrt(n))))
        while n % every:
            every -= 1
        comp = jax.jit(jax.grad(lambda m: loss(m, n, every))).lower(p0.mu_wall).compile()
        mem = comp.memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", float("nan")) / 2**20
        row(f"grad memory, {n} steps", f"{temp:.1f} MiB temporaries (compiled)", f"checkpointed intervals of {every} steps")


def tol(args):
    print("\n4. tol against a fixed number of sweeps")
    scene, params, state = falling_pile("b")
    st = jg.init_contacts(scene, state, jg.Solver(dt=2e-5))
    n_steps = 100 if args.quick else 500
    fixed = jg.Solver(dt=2e-5, sweeps=3)
    dtype = jnp.asarray(state.x).dtype
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), params)
    # a tolerance that leaves about 3 sweeps on average under a cap of 100
    best = None
    for t in (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6):
        sv = jg.Solver(dt=2e-5, sweeps=100, tol=t)
        _, _, info = jax.jit(lambda s: jg.rollout(scene, p, s, sv, n_steps))(st)
        m = float(info["mean_sweeps"])
        if best is None or abs(m - 3) < abs(best[1] - 3):
            best = (sv, m)
    sv, m = best
    f_fixed = jax.jit(lambda s: jg.rollout(scene, p, s, fixed, n_steps)[0].x)
    f_tol = jax.jit(lambda s: jg.rollout(scene, p, s, sv, n_steps)[0].x)
    f_fixed(st).block_until_ready()
    f_tol(st).block_until_ready()
    t_fixed, _ = timed(f_fixed, st, repeat=3)
    t_tol, _ = timed(f_tol, st, repeat=3)
    row(f"tol {sv.tol:.0e} m/s (cap 100, {m:.1f} sweeps/step) / fixed 3 sweeps", f"{t_tol / t_fixed:.2f}x",
        "goal <= 1.5x")


def settled(args):
    print("\n5. the settled pile's sweep against sequential numba (bench_step.py)")
    import subprocess
    cmd = [sys.executable, os.path.join(os.path.dirname(__file__), "bench_step.py")] + (["--quick"] if args.quick else [])
    out = subprocess.run(cmd, capture_output=True, text=True)
    case = "settled pile"
    for ln in out.stdout.splitlines():
        if ln.startswith("== "):
            case = ln[3:].split(":")[0].split(" (")[0]   # bench_step.py measures more than one pile
        if "JAX/numba" in ln:
            ratio = ln.split("JAX/numba =")[1].split()[0]
            row(f"{case}: JAX sweep / sequential numba GS (contact updates per second)", ratio,
                "bench_step.py; goal of issue 2: >= 0.5")
        if "kernel/numba" in ln:
            ratio = ln.split("kernel/numba =")[1].split()[0]
            row(f"{case}: Solver(kernel='numba') sweep / sequential numba GS", ratio,
                "bench_step.py: the library's loop, through XLA's FFI, against the benchmark's own")
    if out.returncode:
        print(out.stderr[-2000:])


def write_readme():
    path = os.path.join(os.path.dirname(__file__), "README.md")
    text = open(path).read()
    begin, end = "<!-- bench_paper:begin -->", "<!-- bench_paper:end -->"
    table = "\n".join(["| what | measured | note |", "|---|---|---|"] +
                      [f"| {a} | {b} | {c} |" for a, b, c in ROWS])
    block = f"{begin}\n{table}\n\nGenerated by `python benchmarks/bench_paper.py --write-readme`.\n{end}"
    if begin in text:
        text = text[:text.index(begin)] + block + text[text.index(end) + len(end):]
    else:
        text = text + "\n\n## The paper's scene: CD against ED, batches, gradients, tol\n\n" + block + "\n"
    from jaxgran.io import atomic_write
    with atomic_write(path, "w") as f:
        f.write(text)


def main():
    args = setup(__doc__.splitlines()[0], lambda ap: (
        ap.add_argument("--write-readme", action="store_true"),
        ap.add_argument("--only", default="fall,batch,grad,tol,settled")))
    parts = {"fall": fall, "batch": batch, "grad": grad, "tol": tol, "settled": settled}
    for name in args.only.split(","):
        parts[name](args)
    if args.write_readme:
        write_readme()


if __name__ == "__main__":
    main()

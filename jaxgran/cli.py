"""The ``jaxgran`` command line (also ``python -m jaxgran``).

    jaxgran demo [--out DIR] [--t-end S] [--dt S] [--sweeps K] [--accelerate] [--n N]
                 [--preset a|b] [--seed S] [--every S] [--x64] [--quiet]

    jaxgran paper (--figure K ... | --all) [--preset a|b] [--engine cd|ed] [--out DIR] ...
    jaxgran crosscheck [--preset a|b] [--seeds K] [--out DIR] ...
    jaxgran crackmap [--preset a|b] [--mu-wall LIST] [--eps LIST] [--seeds K] [--engine cd|ed] [--out DIR] ...
    jaxgran accuracy --out DIR [--quick] [--preset a|b] [--n N] [--t-end S] [--seeds K] [--cases LIST]

Each command is one ``_add_<name>`` + ``_run_<name>`` pair registered in
``_COMMANDS``; the work itself lives in the library (``jaxgran.paper``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from ._types import SOLVER_PRESETS

__all__ = ["main", "build_parser", "DEMO_T_END"]

DEMO_T_END = 0.05   # s; the paper's Fig. 1b shows the pile up to 0.068 s
DEMO_EVERY = 1e-3
_PAPER = SOLVER_PRESETS["paper"]


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default, once: not for on/off flags, nor where the text states one."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (action.default in (None, False, argparse.SUPPRESS) or "default" in text
                or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))):
            return text
        return super()._get_help_string(action)


def _positive(typ, what):
    # argparse already prefixes "argument --dt:"; the message names only the rule
    del what

    def parse(s):
        try:
            val = typ(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {typ.__name__}, got {s!r}") from None
        if not (val > 0 and math.isfinite(val)):
            raise argparse.ArgumentTypeError(f"must be > 0, got {s!r}")
        return val
    return parse


def _add_demo(sub):
    p = sub.add_parser(
        "demo", help="simulate the paper's falling pile and write a figure and the data",
        description=(
            "Simulate the falling pile of Luding et al. (1996): N glass spheres (d = 1 mm) on a "
            "triangular lattice in a box of width 20.2 d, the bottom removed at t = 0, by contact "
            "dynamics. Writes DIR/demo.png (snapshots coloured by impacts per ms, and the "
            "centre-of-mass height vs time) and DIR/demo.npz (final state and records, see "
            "jaxgran.io.load_run), and prints their paths and a one-line summary. "
            f"The default run: 1562 spheres, t-end {DEMO_T_END} s, {round(DEMO_T_END / _PAPER['dt'])} steps of "
            "the 'paper' Solver preset (README: its time); the paper's Fig. 1b goes to --t-end 0.068."),
        formatter_class=_Help)
    p.add_argument("--out", metavar="DIR", default="jaxgran-out",
                   help="output directory (created if missing)")
    p.add_argument("--t-end", metavar="S", type=_positive(float, "--t-end"), default=DEMO_T_END,
                   help="simulated time in seconds (a whole number of --every intervals)")
    p.add_argument("--dt", metavar="S", type=_positive(float, "--dt"), default=None,
                   help=f"time step in seconds (must divide --every; default {_PAPER['dt']:g}, "
                        "jaxgran.Solver.preset('paper'))")
    p.add_argument("--sweeps", metavar="K", type=_positive(int, "--sweeps"), default=None,
                   help=f"Gauss-Seidel sweeps per time step (default {_PAPER['sweeps']}, the 'paper' preset)")
    p.add_argument("--accelerate", action="store_true",
                   help="Nesterov-accelerated sweeps (jaxgran.Solver(accelerate=True)): they spread a "
                        "pile's weight in O(H) sweeps for H layers instead of O(H^2); for piles of "
                        "several hundred layers")
    p.add_argument("--n", metavar="N", type=_positive(int, "--n"), default=1562,
                   help="number of spheres (the paper: 1562; rows of 20 and 19)")
    p.add_argument("--preset", choices=("a", "b"), default="b",
                   help="parameter set: a = Fig. 1a (eps 0.96, eps_wall 0.92, mu 0.5, mu_wall 1.0, "
                        "beta0 0.2); b = Fig. 1b (eps = eps_wall = 0.9, mu = mu_wall = 0.5, beta0 0.2)")
    p.add_argument("--seed", metavar="S", type=int, default=0,
                   help="seed of the random initial velocities (rms 0.05 m/s)")
    p.add_argument("--every", metavar="S", type=_positive(float, "--every"), default=DEMO_EVERY,
                   help="recording interval in seconds (states, impacts per particle)")
    p.add_argument("--x64", action="store_true",
                   help="compute in float64 (enables jax_enable_x64; default float32)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar and no summary; print only the output paths")
    p.set_defaults(func=_run_demo)
    return p


def _whole(a, b):
    """a / b if it is a whole number >= 1 (the run contract's tolerance), else None."""
    from ._run import whole

    k = whole(a, b)
    return k if k else None


def _paper_defaults(args):
    """--dt and --sweeps not given: the "paper" Solver preset's."""
    args.dt = _PAPER["dt"] if args.dt is None else args.dt
    args.sweeps = _PAPER["sweeps"] if args.sweeps is None else args.sweeps


def _run_demo(args, parser):
    _paper_defaults(args)
    k_every = _whole(args.every, args.dt)
    if k_every is None:
        parser.error(f"--every {args.every} s must be a whole multiple of --dt {args.dt} s")
    if _whole(args.t_end, args.every) is None:
        parser.error(f"--t-end {args.t_end} s must be a whole number of --every {args.every} s intervals")
    if args.x64:
        import jax
        jax.config.update("jax_enable_x64", True)

    import numpy as np

    import jaxgran
    from . import io, plotting, scenes

    try:
        scene, params, state = scenes.falling_pile(args.preset, n=args.n, seed=args.seed, bottom=False)
    except ValueError as e:
        parser.error(str(e))
    solver = jaxgran.Solver.preset("paper", dt=args.dt, sweeps=args.sweeps, accelerate=args.accelerate)
    n_steps = _whole(args.t_end, args.dt)
    t0 = time.perf_counter()
    final, rec = jaxgran.simulate(scene, params, state, solver, args.t_end,
                                  record=jaxgran.RECORDABLE,
                                  every=args.every, progress=not args.quiet)
    wall = time.perf_counter() - t0
    info = rec["info"]

    os.makedirs(args.out, exist_ok=True)
    axes = plotting.new_axes(figsize=(11.0, 6.0), ncols=2)
    axes[0].figure.get_layout_engine().set(wspace=0.05)
    times = np.linspace(0.0, float(rec["t"][-1]), min(5, len(rec["t"])))
    tracked = scenes.tracked_particles(args.n)[:1]    # #371 in the paper's pile
    plotting.plot_snapshots(rec, scene, times, ax=axes[0], color_by="impacts",
                            highlight=[scenes.paper_index(k, args.n) for k in tracked])
    axes[0].set_xlabel(f"{args.n} spheres, preset ({args.preset})"
                       + "".join(f"; red, circled: #{k}" for k in tracked), fontsize=9)
    axes[0].figure.suptitle(
        f"Falling pile (Luding et al. 1996) by contact dynamics: bottom removed at t = 0, "
        f"dt = {args.dt:g} s, {args.sweeps} sweeps", fontsize=10)
    plotting.plot_com_height(rec, scene, ax=axes[1])
    axes[1].set_box_aspect(1.0)
    png = io.atomic_savefig(axes[0].figure, os.path.join(args.out, "demo.png"), dpi=120)
    meta = {"command": "demo", "preset": args.preset, "n": args.n, "seed": args.seed, "t_end": args.t_end,
            "dt": args.dt, "sweeps": args.sweeps, "accelerate": args.accelerate, "every": args.every,
            "x64": args.x64,
            "params": {k: float(getattr(params, k)) for k in
                       ("eps", "eps_wall", "mu", "mu_wall", "beta0", "beta0_wall")},
            "wall_seconds": wall, "jaxgran": jaxgran.__version__}
    npz = io.save_run(os.path.join(args.out, "demo.npz"), final, rec, meta)
    print(png)
    print(npz)
    if not args.quiet:
        print(f"demo: {n_steps} steps of {args.dt:g} s in {wall:.1f} s ({n_steps / wall:.1f} steps/s incl. "
              f"compilation), max overlap {info['max_overlap'] / 1e-3:.2e} d, "
              f"regrowths {info['regrowths']}, max residual {info['max_residual']:.2e} m/s")
    return 0


def _add_run_options(p, *, engine: bool):
    """Options shared by ``paper`` and ``crosscheck``: the pile and the engines' settings."""
    p.add_argument("--preset", choices=("a", "b"), default="b",
                   help="the paper's parameter set: (a) eps 0.96, eps_w 0.92, mu 0.5, mu_w 1.0; "
                        "(b) eps = eps_w = 0.9, mu = mu_w = 0.5; beta0 = beta0_w = 0.2 in both")
    if engine:
        p.add_argument("--engine", choices=("cd", "ed"), default="ed",
                       help="cd: contact dynamics (jaxgran.simulate); ed: event-driven (jaxgran.ed)")
    p.add_argument("--out", metavar="DIR", default="jaxgran-out", help="output directory (created if missing)")
    p.add_argument("--n", metavar="N", type=_positive(int, "--n"), default=1562,
                   help="number of spheres (the paper: 1562; others are relaxed once and cached)")
    p.add_argument("--t-end", metavar="S", type=_positive(float, "--t-end"), default=0.1,
                   help="simulated time after the bottom is removed, s (a whole number of ms)")
    p.add_argument("--dt", metavar="S", type=_positive(float, "--dt"), default=None,
                   help=f"CD time step, s (must divide 1 ms; default {_PAPER['dt']:g}, "
                        "jaxgran.Solver.preset('paper'))")
    p.add_argument("--sweeps", metavar="K", type=_positive(int, "--sweeps"), default=None,
                   help=f"CD Gauss-Seidel sweeps per step (default {_PAPER['sweeps']}, the 'paper' preset)")
    p.add_argument("--tc", metavar="S", type=float, default=1e-5,
                   help="ED TC-model duration, s (0 switches the model off)")
    p.add_argument("--x64", action="store_true", help="CD in float64 (default float32)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary lines")


def _add_paper(sub):
    p = sub.add_parser(
        "paper", help="the paper's Figures 1-7 (PNG and the data behind each)",
        description=(
            "Run the paper's falling pile (1562 spheres relaxed as in the paper, bottom removed at t = 0) "
            "with one engine and write its Figures 1-7 as DIR/figure<K>-<preset>-<engine>.png, the data "
            "behind each as .npz beside it, and the whole run as DIR/run-<preset>-<engine>.npz "
            "(jaxgran.io.load_run). Figures: 1 snapshots coloured by collisions per ms; 2 V_z and omega r "
            "of #371 with -g t; 3 omega of #371, #390, #409, #428; 4 their collisions per ms (log-lin); "
            "5 K(z) at several times; 6 pp(z) at several times (log-lin); 7 spin map and velocity-change "
            "lines. Wall time on 2 CPU cores: ED a few seconds, CD a few minutes."),
        formatter_class=_Help)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--figure", metavar="K", type=int, nargs="+", choices=range(1, 8),
                       help="figure number(s), 1..7")
    which.add_argument("--all", action="store_true", help="all seven figures")
    _add_run_options(p, engine=True)
    p.add_argument("--seed", metavar="S", type=int, default=0, help="seed of the initial velocities")
    p.add_argument("--animate", action="store_true",
                   help="also write the run as a movie, DIR/run-<preset>-<engine>.mp4 (with ffmpeg) or .gif, "
                        "coloured by collisions per ms (a few minutes for the paper's pile to 0.1 s)")
    p.set_defaults(func=_run_paper)
    return p


def _add_crosscheck(sub):
    p = sub.add_parser(
        "crosscheck", help="run CD and ED on the same piles and report their agreement",
        description=(
            "Run both engines on the relaxed piles of seeds 0..K-1 and write DIR/crosscheck-<preset>.md "
            "(a table: centre-of-mass height and velocity, side-wall impulse, K(z) and pp(z) distances, "
            "momentum-transfer rates, first crack time and height; with, for scale, the same distances "
            "between ED runs of two seeds), DIR/crosscheck-<preset>.png (overlay plots) and "
            "DIR/crosscheck-<preset>.npz. Each CD run of the paper's pile takes a few minutes on 2 cores."),
        formatter_class=_Help)
    p.add_argument("--seeds", metavar="K", type=_positive(int, "--seeds"), default=2,
                   help="number of initial conditions (seeds 0..K-1)")
    _add_run_options(p, engine=False)
    from .accuracy import REFERENCE_TC
    p.set_defaults(func=_run_crosscheck, tc=REFERENCE_TC)     # ED converged in tc
    return p


def _check_tc(tc, parser):
    if not (math.isfinite(tc) and tc >= 0):
        parser.error(f"--tc must be a number of seconds >= 0, got {tc}")


def _check_run_options(args, parser):
    _paper_defaults(args)
    if _whole(1e-3, args.dt) is None:
        parser.error(f"--dt {args.dt} s must divide the 1 ms output interval")
    if _whole(args.t_end, 1e-3) is None:
        parser.error(f"--t-end {args.t_end} s must be a whole number of milliseconds")
    _check_tc(args.tc, parser)
    if args.x64:
        import jax
        jax.config.update("jax_enable_x64", True)


def _run_paper(args, parser):
    _check_run_options(args, parser)
    from . import figures, io, paper

    numbers = sorted(figures.FIGURES) if args.all else sorted(set(args.figure))
    try:
        scene, params, final, rec, meta = paper.run(
            args.preset, args.engine, n=args.n, seed=args.seed, t_end=args.t_end, every=1e-3, dt=args.dt,
            sweeps=args.sweeps, tc=args.tc, progress=not args.quiet)
    except ValueError as e:
        parser.error(str(e))
    meta["command"] = "paper"
    paths = [io.save_run(os.path.join(args.out, f"run-{args.preset}-{args.engine}.npz"), final, rec, meta)]
    paths += paper.write_figures(rec, scene, args.preset, args.engine, args.out, numbers, meta)
    if args.animate:
        from .plotting import animate
        paths.append(animate(scene, rec, os.path.join(args.out, f"run-{args.preset}-{args.engine}"),
                             color_by="impacts"))
    print("\n".join(paths))
    if not args.quiet:
        print(f"paper: preset ({args.preset}), {args.engine.upper()}, {args.n} spheres, 0-{args.t_end:g} s "
              f"in {meta['wall_seconds']:.1f} s; figures {', '.join(map(str, numbers))}")
    return 0


def _run_crosscheck(args, parser):
    _check_run_options(args, parser)
    from . import paper

    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr))
    try:
        res = paper.crosscheck(args.preset, args.seeds, args.out, n=args.n, t_end=args.t_end, dt=args.dt,
                               sweeps=args.sweeps, tc=args.tc, progress=not args.quiet, log=log)
    except ValueError as e:
        parser.error(str(e))
    print("\n".join(res["paths"]))
    return 0


def _floats(s):
    try:
        vals = [float(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}")
    return vals


def _add_crackmap(sub):
    from .accuracy import REFERENCE_TC
    from .crackmap import EPS, MU_WALL, T_CRACK
    p = sub.add_parser(
        "crackmap", help="heat maps over (mu_w, eps) of the chance of a crack across the falling pile",
        description=(
            "Run the paper's falling pile over a grid of wall friction mu_w and restitution eps "
            "(eps_w = eps; the preset's mu and beta0) from seeds 0..K-1 and write "
            "DIR/crackmap-<preset>-<engine>.png (heat maps: the probability of a crack across the "
            "channel before t-end, the mean time of the first crack, the mean deceleration / g), the "
            ".csv of those numbers beside it and the .npz of the whole sweep (jaxgran.SweepResult). "
            "ED runs one member per CPU core; CD runs the grid as one batched program."),
        formatter_class=_Help)
    p.add_argument("--mu-wall", metavar="LIST", type=_floats, default=list(MU_WALL),
                   help="wall friction values, comma-separated (default %s)" % ",".join(map(str, MU_WALL)))
    p.add_argument("--eps", metavar="LIST", type=_floats, default=list(EPS),
                   help="restitution values (particles and walls), comma-separated (default %s)"
                        % ",".join(map(str, EPS)))
    p.add_argument("--seeds", metavar="K", type=_positive(int, "--seeds"), default=8,
                   help="initial conditions per cell (seeds 0..K-1)")
    p.add_argument("--workers", metavar="K", type=_positive(int, "--workers"), default=None,
                   help="ED worker processes; CD: JAX CPU devices, each running its share of the grid "
                        "(default: one per CPU core)")
    _add_run_options(p, engine=True)
    # ED converged in tc (the accuracy chart's reference), not ED's 1e-5 s regularisation
    p.set_defaults(func=_run_crackmap, t_end=T_CRACK, preset="a", tc=REFERENCE_TC)
    return p


def _use_cpu_devices(k, members, parser):
    """One JAX CPU device per core (or ``k``; never more than the ``members``), so that
    ``jaxgran.sweep`` maps its members on every core; possible only before JAX's first
    computation (a ``--workers`` that comes too late, as in a process that already ran JAX,
    is an error; the default then keeps the devices there are)."""
    import os

    import jax
    try:         # on an accelerator the CPU devices go unused: harmless
        jax.config.update("jax_num_cpu_devices", k or max(1, min(os.cpu_count() or 1, members)))
    except RuntimeError as e:
        if k is not None:
            parser.error(f"--workers {k}: {e}")


def _run_crackmap(args, parser):
    if args.engine == "cd":
        _use_cpu_devices(args.workers, len(args.mu_wall) * len(args.eps) * args.seeds, parser)
    _check_run_options(args, parser)
    from . import crackmap

    executor = None
    if args.workers is not None and args.engine == "ed":
        import concurrent.futures
        import multiprocessing
        executor = concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        res = crackmap.crackmap(args.preset, args.mu_wall, args.eps, args.seeds, args.engine, args.out, n=args.n,
                                t_end=args.t_end, dt=args.dt, sweeps=args.sweeps, tc=args.tc,
                                progress=not args.quiet, executor=executor)
    except ValueError as e:
        parser.error(str(e))
    finally:
        if executor is not None:
            executor.shutdown()
    print("\n".join(res["paths"]))
    if not args.quiet:
        r = res["result"]
        print(f"crackmap: preset ({args.preset}), {args.engine.upper()}, {r.size} members in "
              f"{r.info['wall_time_s']:.1f} s")
    return 0


def _add_accuracy(sub):
    p = sub.add_parser(
        "accuracy", help="what accuracy costs in time: errors against wall time over dt, sweeps, tol, accelerate",
        description=(
            "Run the CD solver over a grid of its knobs (dt, sweeps, tol, accelerate; one at a time around a "
            "base point) on closed-form cases (binary collision, bouncing ball, slide-to-roll, incline, static "
            "column) and on the paper's falling pile against the ED engine on the same relaxed piles (errors "
            "over ED's seed-to-seed spread). Writes DIR/accuracy-<preset>.csv (every point), "
            "DIR/accuracy-<preset>.png (error against wall time, one curve per knob, the Pareto front, ED's "
            "time) and DIR/accuracy-<preset>.md (the table). --quick: a 120-sphere pile for 0.02 s, two values "
            "of dt and of sweeps, two seeds (a minute or two, mostly compiling); the full grid on the paper's "
            "pile takes hours on 2 cores."),
        formatter_class=_Help)
    p.add_argument("--out", metavar="DIR", default="jaxgran-out", help="output directory (created if missing)")
    p.add_argument("--quick", action="store_true", help="the small grid (see above)")
    p.add_argument("--preset", choices=("a", "b"), default="b", help="the paper's parameter set of the pile")
    p.add_argument("--n", metavar="N", type=_positive(int, "--n"), default=None,
                   help="spheres in the pile (default 120 with --quick, else 1562)")
    p.add_argument("--t-end", metavar="S", type=_positive(float, "--t-end"), default=None,
                   help="simulated time of the pile, s, whole ms (default 0.02 with --quick, else 0.1)")
    p.add_argument("--seeds", metavar="K", type=_positive(int, "--seeds"), default=None,
                   help="piles of seeds 0..K-1, K >= 2 (default 2 with --quick, else 3)")
    p.add_argument("--cases", metavar="LIST", default=None,
                   help="closed-form cases, comma-separated, of collision, ball, slide, incline, column, "
                        "energy, ball_grad, or 'none' (default: ball,slide with --quick, else all)")
    p.add_argument("--knobs", metavar="LIST", default=None,
                   help="only these knobs' curves, comma-separated, of dt, sweeps, tol, accelerate, or 'none' "
                        "(only the references: ED and ED against itself) (default: all; with --quick: dt, sweeps)")
    p.add_argument("--null-reps", metavar="K", type=int, default=None,
                   help="reruns of ED against itself (every pile, velocities perturbed by 1e-6 m/s), whose "
                        "scores set the rule 'within ED's spread'; 0: none (default 2 with --quick, else 8)")
    p.add_argument("--merge", metavar="DIR", nargs="+", default=None,
                   help="run nothing: join the outputs of runs of this preset made with different --knobs "
                        "(e.g. one per core) into --out, as one run over all of them would write")
    p.add_argument("--tc", metavar="S", type=float, default=None,
                   help="the ED reference's TC model duration, s (default 1e-8: ED converged in tc; "
                        "ED's own default 1e-5 moves the pile's fall by more than its seed spread)")
    p.add_argument("--write-docs", metavar="FILE", default=None,
                   help="also splice the table into this Markdown file (as docs/accuracy.md is made)")
    p.add_argument("--write-readme", metavar="FILE", default=None,
                   help="also splice the presets' table (from DIR's charts of both presets) into this Markdown "
                        "file (as README.md's is made)")
    p.add_argument("--quiet", action="store_true", help="print only the output paths")
    p.set_defaults(func=_run_accuracy)
    return p


def _run_accuracy(args, parser):
    if args.tc is not None:
        _check_tc(args.tc, parser)
    if args.t_end is not None and _whole(args.t_end, 1e-3) is None:
        parser.error(f"--t-end {args.t_end} s must be a whole number of milliseconds")
    from . import accuracy

    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr))
    stem = os.path.join(args.out, f"accuracy-{args.preset}")
    if args.merge:
        try:
            accuracy.merge(args.out, args.preset, args.merge, write_docs=args.write_docs, log=log)
        except (ValueError, OSError) as e:
            parser.error(str(e))
        _write_presets(args, parser)
        print("\n".join(stem + ext for ext in (".csv", ".png", ".md")))
        return 0
    knobs = None
    if args.null_reps is not None and args.null_reps < 0:
        parser.error(f"--null-reps {args.null_reps}: must be >= 0")
    if args.knobs == "none":
        knobs = {}
    elif args.knobs is not None:
        names = [k for k in args.knobs.split(",") if k]
        full = accuracy.QUICK_KNOBS if args.quick else accuracy.KNOBS
        bad = [k for k in names if k not in accuracy.KNOBS]
        if bad or not names:
            parser.error(f"--knobs {args.knobs!r}: the knobs are {', '.join(accuracy.KNOBS)}")
        knobs = {k: full.get(k, accuracy.KNOBS[k]) for k in names}
    try:
        cases = None if args.cases is None else () if args.cases == "none" else tuple(args.cases.split(","))
        accuracy.run(args.out, quick=args.quick, preset=args.preset, n=args.n, t_end=args.t_end,
                     seeds=args.seeds, cases=cases, write_docs=args.write_docs, log=log, knobs=knobs,
                     null_reps=args.null_reps,
                     **({} if args.tc is None else dict(tc=args.tc)))
    except ValueError as e:
        parser.error(str(e))
    _write_presets(args, parser)
    print("\n".join(stem + ext for ext in (".csv", ".png", ".md")))
    return 0


def _write_presets(args, parser):
    if not args.write_readme:
        return
    from . import accuracy
    paths = {p: os.path.join(args.out, f"accuracy-{p}.csv") for p in ("a", "b")}
    missing = [v for v in paths.values() if not os.path.exists(v)]
    if missing:
        parser.error(f"--write-readme needs the charts of both presets in --out; {missing[0]} is missing")
    accuracy.splice(args.write_readme, accuracy.presets_table({p: accuracy.read_csv(v) for p, v in paths.items()}),
                    "presets")


_COMMANDS = (_add_demo, _add_paper, _add_crosscheck, _add_crackmap, _add_accuracy)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxgran",
        description=("jaxgran: contact dynamics in JAX for dense 2D granular flow of hard spheres "
                     "(Luding, Duran, Clement, Rajchenbach 1996). Run 'jaxgran COMMAND --help' for the "
                     "options of a command."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    from . import __version__
    parser.add_argument("--version", action="version", version=f"jaxgran {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    subparsers = {add.__name__[5:]: add(sub) for add in _COMMANDS}
    parser._jaxgran_subparsers = subparsers
    # 'jaxgran --help' explains every option of every command, not only the command names
    parser.epilog = "\n".join(
        [f"---- jaxgran {name} ----\n{sp.format_help()}" for name, sp in subparsers.items()]
        )
    return parser


def main(argv=None) -> int:
    """Entry point of the ``jaxgran`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    sub = parser._jaxgran_subparsers[args.command]
    return args.func(args, sub)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Controlled experiments on the choices the paper leaves open, for preset (b)'s crack (issue 17).

    python benchmarks/crack_study.py                  # the full study (~1 h on 2 busy cores, empty cache)
    python benchmarks/crack_study.py --quick          # a tiny version (200 spheres, 2 seeds, 3 points)
    python benchmarks/crack_study.py --out DIR --seeds 12 --cd-seeds 2
    python benchmarks/crack_study.py --cd-point "mu_w = 0.7" --write-doc   # as in docs/cracks.md

Every point changes one choice of the preset (b) run (``scenes.falling_pile("b")``,
relaxed pile, bottom removed at t = 0, ED with the TC model tc = 1e-5 s, 0.1 s,
states every 1 ms) and runs it for seeds 0..K-1 with the event-driven engine
(``--cd-seeds`` of the preset point also with contact dynamics).  The groups:

  initial   the initial state: thermostat target v_rms, thermostat off, a fixed
            relaxation time t_r, the bare Delta = 0.01 lattice, a pile settled on
            the floor under its own dissipative law before the bottom goes;
  tc        the TC model: tc from 0 to 1e-4 s, and what happens inside tc
            (friction kept throughout: tc_smooth = 0; dropped: tc_smooth = tc);
  wall      the wall law near (b): beta0_wall, mu_wall;
  detector  the crack detector (gap threshold and minimum piece size) on the
            preset point's runs.

Per run (``measure``): the first crack before 0.08 s (``observables.first_crack``)
at gap 0.05 d and 0.1 d (minimum piece: one channel row, 20 spheres) -- its time,
height and the spheres below it; the most cracks open at once (gap 0.1 d); #371's
stick episodes at the right wall (``observables.stick_episodes``): count, longest,
whether one overlaps 50-65 ms (the paper's sticking at 0.055 s); the arch time
(first 1 ms window after 25 ms whose largest layer pressure pp, the paper's eq. 4
over two-row layers, exceeds 10 times its 20-25 ms level: the paper's "increase in
pressure of about one order of magnitude"); the N_c peak time; the side walls'
mean normal force over the first 2 ms of the fall in units of the pile's weight
(the horizontal stress the initial state carries); v_cm at 0.1 s.

Outputs, written atomically into ``--out`` (default docs/cracks/): crack_runs.csv
(one row per run), crack_table.csv (one row per point), crack_table.md (the
tables).  Runs are cached as JSON in ``<relaxed_cache_dir()>/crack_study`` (key:
the point's settings, seed, engine, n, t_end), so a rerun only runs what changed;
``--no-cache`` runs everything afresh.  Relaxed piles are cached as
``falling_pile`` does.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io as _io
import json
import math
import os
import sys
import time

import numpy as np

from jaxgran import io, observables as ob, paper, scenes

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "reports"))
from readme_block import check_block, write_block  # noqa: E402

DOC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "cracks.md")
BEGIN, END = "<!-- crack-table:begin -->", "<!-- crack-table:end -->"

T_END = 0.1          # s
T_CRACK = 0.08       # s: cracks counted before this time
STICK_WINDOW = (0.050, 0.065)   # s: the paper's sticking of #371 at 0.055 s
EVERY = 1e-3
RECORD = ("states", "impacts", "impulse", "wall_impulse")
ARCH_FACTOR = 10.0
BIG = 150   # spheres: a "big" crack splits the pile into two pieces of at least this many (about 8 rows)

# (group, label, falling_pile keywords, jaxgran.ed.simulate keywords)
POINTS = [
    ("preset", "preset (b)", {}, {}),
    ("tc", "tc = 0 (TC off)", {}, dict(tc=0.0)),
    ("tc", "tc = 1e-6 s", {}, dict(tc=1e-6)),
    ("tc", "tc = 3e-5 s", {}, dict(tc=3e-5)),
    ("tc", "tc = 1e-4 s", {}, dict(tc=1e-4)),
    ("tc", "friction kept inside tc (tc_smooth = 0)", {}, dict(tc_smooth=0.0)),
    ("tc", "friction dropped inside tc (tc_smooth = tc)", {}, dict(tc_smooth=1e-5)),
    ("wall", "beta0_w = 0", dict(beta0_wall=0.0), {}),
    ("wall", "beta0_w = 0.4", dict(beta0_wall=0.4), {}),
    ("wall", "mu_w = 0.3", dict(mu_wall=0.3), {}),
    ("wall", "mu_w = 0.6", dict(mu_wall=0.6), {}),
    ("wall", "mu_w = 0.7", dict(mu_wall=0.7), {}),
    ("wall", "mu_w = 0.8", dict(mu_wall=0.8), {}),
    ("wall", "mu_w = 1.0", dict(mu_wall=1.0), {}),
    ("initial", "v_rms 0.03 m/s", dict(v_rms=0.03), {}),
    ("initial", "v_rms 0.04 m/s", dict(v_rms=0.04), {}),
    ("initial", "v_rms 0.06 m/s", dict(v_rms=0.06), {}),
    ("initial", "v_rms 0.08 m/s", dict(v_rms=0.08), {}),
    ("initial", "v_rms 0.08 m/s, t_r = 150 ms", dict(v_rms=0.08, t_relax=0.15), {}),
    ("initial", "thermostat off", dict(thermostat=False), {}),
    ("initial", "thermostat off, t_r = 150 ms", dict(thermostat=False, t_relax=0.15), {}),
    ("initial", "t_r = 20 ms", dict(t_relax=0.02), {}),
    ("initial", "t_r = 300 ms", dict(t_relax=0.3), {}),
    ("initial", "bare lattice (no relaxation)", dict(relaxed=False), {}),
    ("initial", "settled 10 ms on the floor", dict(settle=0.01), {}),
]
QUICK_POINTS = ("preset (b)", "v_rms 0.08 m/s", "tc = 3e-5 s")
DETECTOR = [(g, m) for g in (0.02, 0.05, 0.1, 0.2) for m in (20, 100, 300)]
MAX_EVENTS = 30_000_000   # a run that needs more (collapse without TC) counts as failed


def _window(rec, t1):
    """The records up to output time t1 (states only: what the crack detector reads)."""
    k = int(np.searchsorted(rec["t"], t1 + 1e-9))
    return {"t": rec["t"][:k], "x": rec["x"][:k]}


def _crack_dict(c):
    return None if c is None else dict(t=c.t, z=c.z, n_below=c.n_below, n_above=c.n_above, opening=c.opening)


def arch_time(rec, scene, factor=ARCH_FACTOR):
    """First 1 ms window start (s) in [25, 95] ms where max_z pp over that ms exceeds
    ``factor`` times the 20-25 ms level (per ms); NaN if none."""
    base = ob.pressure_profile(rec, 0.02, window=5e-3, scene=scene)[1].max() / 5
    for t in np.round(np.arange(0.025, 0.0951, 1e-3), 6):
        if ob.pressure_profile(rec, float(t), window=1e-3, scene=scene)[1].max() > factor * base:
            return float(t)
    return math.nan


def measure(rec, scene, detector=False) -> dict:
    """The per-run numbers (JSON-ready) of one fall; see the module docstring."""
    n = np.shape(scene.radius)[0]
    tracked = scenes.paper_index(paper.paper_particles(n)[0])
    early = _window(rec, T_CRACK)
    out = {}
    for g in (0.05, 0.1):
        found = ob.cracks(early, scene, gap=g)
        out[f"crack_{g:g}"] = _crack_dict(found[0] if found else None)
        if g == 0.1:
            per_t = {}
            for c in found:
                per_t[c.t] = per_t.get(c.t, 0) + 1
            out["max_open_cracks"] = max(per_t.values(), default=0)
        out[f"big_{g:g}"] = _crack_dict(ob.first_crack(early, scene, gap=g, min_size=BIG))
    if detector:
        out["detector"] = {f"{g:g}/{m}": _crack_dict(ob.first_crack(early, scene, gap=g, min_size=m))
                           for g, m in DETECTOR}
    st = ob.stick_episodes(rec, scene, tracked)
    lo, hi = STICK_WINDOW
    out.update(sticks=len(st), stick_longest=max((b - a for a, b in st), default=0.0),
               stick_first=st[0][0] if st else math.nan,
               stick_at_arch=any(a <= hi and b >= lo for a, b in st))
    out["arch_t"] = arch_time(rec, scene)
    nc = ob.collision_rate(rec).mean(axis=1)
    out["nc_peak_t"] = float(rec["t_bins"][int(np.argmax(nc))])
    weight = float(np.sum(np.asarray(scene.mass, float))) * 9.81
    f = ob.wall_force(rec)[:2, :2, 0]          # left pushed to -x, right to +x
    out["side_force_0"] = float(np.mean(f[:, 1] - f[:, 0]) / 2 / weight)
    out["v_end"] = float(ob.centre_of_mass(rec, scene)["v_z"][-1])
    return out


def run_one(pile, law, sim, seed, engine, n, t_end, cd_settings=(1e-5, 20)):
    """One fall: (measurements, seconds).  ``pile``/``law`` go to falling_pile, ``sim`` to ED."""
    try:
        scene, params, state = scenes.falling_pile("b", n=n, seed=seed, **pile, **law)
    except RuntimeError as e:   # a protocol whose relaxation never becomes stationary
        return {"failed": f"preparation: {str(e)[:120]}"}, 0.0
    t0 = time.perf_counter()
    if engine == "ed":
        from jaxgran import ed
        try:
            _, rec = ed.simulate(scene, params, state, t_end, record=RECORD, every=EVERY,
                                 max_events=MAX_EVENTS, **sim)
        except (ed.InelasticCollapseError, ed.EventLimitError) as e:
            return {"failed": f"{type(e).__name__}: {str(e)[:120]}"}, time.perf_counter() - t0
    else:
        import jaxgran
        dt, sweeps = cd_settings
        _, rec = jaxgran.simulate(scene, params, state, jaxgran.Solver(dt=dt, sweeps=sweeps), t_end,
                                  record=RECORD, every=EVERY)
        rec = {k: np.asarray(v) for k, v in rec.items()}
    seconds = time.perf_counter() - t0
    return measure(rec, scene, detector=(not pile and not law and not sim)), seconds


def _key(label_spec, seed, engine, n, t_end):
    full = json.dumps(dict(spec=label_spec, seed=seed, engine=engine, n=n, t_end=t_end, v=2), sort_keys=True)
    return hashlib.sha256(full.encode()).hexdigest()[:16]


def cached_run(group, label, pile, sim, seed, engine, n, t_end, use_cache, log, run=True):
    law = {k: v for k, v in pile.items() if k in ("beta0_wall", "mu_wall", "eps_wall", "mu", "eps", "beta0")}
    protocol = {k: v for k, v in pile.items() if k not in law}
    spec = dict(pile=protocol, law=law, sim=sim)
    folder = os.path.join(scenes.relaxed_cache_dir(), "crack_study")
    path = os.path.join(folder, _key(spec, seed, engine, n, t_end) + ".json")
    if use_cache and os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    if not run:
        return None
    t0 = time.perf_counter()
    m, seconds = run_one(protocol, law, sim, seed, engine, n, t_end)
    m.update(group=group, point=label, seed=seed, engine=engine, run_seconds=seconds,
             total_seconds=time.perf_counter() - t0)
    with io.atomic_write(path, "w") as f:
        json.dump(m, f)
    log(f"{label} seed {seed} {engine}: {m['total_seconds']:.1f} s" + (f" FAILED {m['failed']}"
                                                                        if "failed" in m else ""))
    return m


# ----------------------------------------------------------------- tables

def _med(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.median(xs)) if xs else math.nan


def _rng(xs, scale=1e3, fmt="{:.0f}"):
    xs = [x * scale for x in xs if x is not None and math.isfinite(x)]
    if not xs:
        return "-"
    lo, hi, med = min(xs), max(xs), float(np.median(xs))
    return fmt.format(med) if lo == hi else f"{fmt.format(med)} ({fmt.format(lo)}-{fmt.format(hi)})"


def summarise(runs):
    """One row per (group, point, engine), JSON/CSV-ready."""
    rows = []
    order = []
    for r in runs:
        k = (r["group"], r["point"], r["engine"])
        if k not in order:
            order.append(k)
    for k in order:
        rs = [r for r in runs if (r["group"], r["point"], r["engine"]) == k]
        ok = [r for r in rs if "failed" not in r]
        row = dict(group=k[0], point=k[1], engine=k[2], seeds=len(rs), failed=len(rs) - len(ok))
        if ok:
            for g in ("0.05", "0.1"):
                cs = [r[f"crack_{g}"] for r in ok]
                hit = [c for c in cs if c]
                row[f"p_crack_{g}"] = len(hit) / len(ok)
                row[f"crack_t_{g}"] = _med([c["t"] for c in hit])
                row[f"crack_z_{g}"] = _med([c["z"] for c in hit])
                row[f"crack_below_{g}"] = _med([c["n_below"] for c in hit])
                row[f"_t_{g}"] = [c["t"] for c in hit]
                row[f"_z_{g}"] = [c["z"] for c in hit]
                row[f"_below_{g}"] = [c["n_below"] for c in hit]
                big = [r[f"big_{g}"] for r in ok if r[f"big_{g}"]]
                row[f"p_big_{g}"] = len(big) / len(ok)
                row[f"big_t_{g}"] = _med([c["t"] for c in big])
                row[f"big_below_{g}"] = _med([c["n_below"] for c in big])
                row[f"_big_t_{g}"] = [c["t"] for c in big]
                row[f"_big_below_{g}"] = [c["n_below"] for c in big]
            row["p_multi_crack"] = float(np.mean([r["max_open_cracks"] >= 2 for r in ok]))
            row["sticks_mean"] = float(np.mean([r["sticks"] for r in ok]))
            row["stick_longest_max"] = float(np.max([r["stick_longest"] for r in ok]))
            row["p_stick_at_arch"] = float(np.mean([r["stick_at_arch"] for r in ok]))
            row["arch_t"] = _med([r["arch_t"] for r in ok])
            row["_arch"] = [r["arch_t"] for r in ok]
            row["p_arch"] = float(np.mean([math.isfinite(r["arch_t"]) for r in ok]))
            row["nc_peak_t"] = _med([r["nc_peak_t"] for r in ok])
            row["_nc"] = [r["nc_peak_t"] for r in ok]
            row["side_force_0"] = float(np.mean([r["side_force_0"] for r in ok]))
            row["v_end"] = float(np.mean([r["v_end"] for r in ok]))
        rows.append(row)
    return rows


CSV_COLUMNS = ["group", "point", "engine", "seeds", "failed", "p_crack_0.05", "crack_t_0.05", "crack_z_0.05",
               "crack_below_0.05", "p_crack_0.1", "crack_t_0.1", "crack_z_0.1", "crack_below_0.1", "p_big_0.05",
               "big_t_0.05", "big_below_0.05", "p_big_0.1", "big_t_0.1", "big_below_0.1", "p_multi_crack",
               "sticks_mean", "stick_longest_max", "p_stick_at_arch", "p_arch", "arch_t", "nc_peak_t",
               "side_force_0", "v_end"]
RUN_COLUMNS = ["group", "point", "engine", "seed", "failed", "crack_0.05_t", "crack_0.05_z", "crack_0.05_below",
               "crack_0.1_t", "crack_0.1_z", "crack_0.1_below", "big_0.05_t", "big_0.05_below", "big_0.1_t",
               "big_0.1_below", "max_open_cracks", "sticks", "stick_longest",
               "stick_first", "stick_at_arch", "arch_t", "nc_peak_t", "side_force_0", "v_end", "run_seconds"]


def _csv(rows, columns):
    buf = _io.StringIO()
    w = csv.DictWriter(buf, columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in columns})
    return buf.getvalue()


def _flat(r):
    out = {k: v for k, v in r.items() if not isinstance(v, dict)}
    for g in ("0.05", "0.1"):
        c = r.get(f"crack_{g}")
        for f, name in (("t", "t"), ("z", "z"), ("n_below", "below")):
            out[f"crack_{g}_{name}"] = c[f] if c else None
        c = r.get(f"big_{g}")
        for f, name in (("t", "t"), ("n_below", "below")):
            out[f"big_{g}_{name}"] = c[f] if c else None
    return out


def markdown(rows, runs, n, t_end, seeds) -> str:
    lines = [f"# Crack study, preset (b): {n} spheres, 0-{t_end:g} s, seeds 0-{seeds - 1} per point",
             "", "Generated by `python benchmarks/crack_study.py` (do not edit by hand).  Each point changes one "
             "choice of the preset (b) run; ED unless the engine column says CD.  P(crack): share of seeds with "
             "a spanning crack (two pieces of >= 20 spheres each) before 80 ms at that gap; t, z, below: median "
             "(min-max) time in ms, height in mm (the paper's pile starts at 0-62 mm and falls) and spheres below it; "
             "big: the same for a crack between two pieces of >= 150 spheres each (about 8 rows: the paper's one "
             "strong crack splits a large upper from a small lower part, below #371, whose row 18 has 351 "
             "spheres below it), P, median (min-max) ms and spheres below; "
             "multi: share of seeds with >= 2 cracks open at once (gap 0.1 d); #371 sticks: mean episodes per "
             "run, longest over the runs in ms, share with an episode in 50-65 ms; arch: share of runs whose "
             "max layer pp rises 10-fold over its 20-25 ms level, and the median time (ms) it does; N_c peak: "
             "median time of the largest mean collision rate; F_side(0): "
             "side-wall normal force over the first 2 ms, in pile weights; v_end: mean v_cm at 0.1 s.", "",
             "| group | point | engine | runs (failed) | P(crack) 0.05 d | t, z, below (0.05 d) | P(crack) 0.1 d | "
             "t, z, below (0.1 d) | big 0.05 d: P, t, below | big 0.1 d: P, t, below | multi | "
             "#371 sticks: mean, longest ms, P(50-65 ms) | arch: P, t ms | N_c peak ms | "
             "F_side(0) W | v_end m/s |", "|" + "---|" * 16]
    for r in rows:
        if "p_crack_0.1" not in r:
            lines.append(f"| {r['group']} | {r['point']} | {r['engine'].upper()} | {r['seeds']} ({r['failed']}) | "
                         + " | ".join(["-"] * 12) + " |")
            continue
        cells = []
        for g in ("0.05", "0.1"):
            cells.append(f"{r[f'p_crack_{g}']:.2f}")
            cells.append("-" if not r[f"_t_{g}"] else
                         f"{_rng(r[f'_t_{g}'])}; {_rng(r[f'_z_{g}'])}; {_rng(r[f'_below_{g}'], 1)}")
        for g in ("0.05", "0.1"):
            cells.append(f"{r[f'p_big_{g}']:.2f}" + ("" if not r[f"_big_t_{g}"] else
                         f"; {_rng(r[f'_big_t_{g}'])}; {_rng(r[f'_big_below_{g}'], 1)}"))
        lines.append(
            f"| {r['group']} | {r['point']} | {r['engine'].upper()} | {r['seeds']} ({r['failed']}) | "
            + " | ".join(cells)
            + f" | {r['p_multi_crack']:.2f} | {r['sticks_mean']:.1f}, {r['stick_longest_max'] * 1e3:.0f}, "
              f"{r['p_stick_at_arch']:.2f} | {r['p_arch']:.2f}, {_rng(r['_arch'])} | {_rng(r['_nc'])} | "
              f"{r['side_force_0']:.3f} | {r['v_end']:.3f} |")
    det = [r for r in runs if r["point"] == "preset (b)" and r["engine"] == "ed" and "detector" in r]
    if det:
        lines += ["", f"## The crack detector on the preset (b) ED runs ({len(det)} seeds)", "",
                  "P(crack before 80 ms), and the median time (ms) and spheres below it, for each gap threshold "
                  "(surface gap, in diameters, below which two spheres are linked) and minimum piece size "
                  "(spheres in each of the two pieces; 20 = one channel row, the default).", "",
                  "| gap / min piece | " + " | ".join(str(m) for m in (20, 100, 300)) + " |", "|---|---|---|---|"]
        for g in (0.02, 0.05, 0.1, 0.2):
            cells = []
            for m in (20, 100, 300):
                cs = [r["detector"][f"{g:g}/{m}"] for r in det]
                hit = [c for c in cs if c]
                cells.append(f"{len(hit) / len(cs):.2f}" + (f" ({_rng([c['t'] for c in hit])} ms, "
                                                           f"{_rng([c['n_below'] for c in hit], 1)} below)"
                                                           if hit else ""))
            lines.append(f"| {g:g} d | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join("docs", "cracks"), help="output folder (default docs/cracks)")
    ap.add_argument("--seeds", type=int, default=12, help="ED seeds per point (0..K-1; default 12)")
    ap.add_argument("--cd-seeds", type=int, default=2, help="CD seeds of the preset point (default 2)")
    ap.add_argument("--cd-point", action="append", default=[], metavar="LABEL",
                    help="also run --cd-seeds CD seeds of this point (repeatable)")
    ap.add_argument("--groups", default="preset,initial,tc,wall", help="comma-separated groups to run")
    ap.add_argument("--quick", action="store_true", help="tiny version: 200 spheres, 2 seeds, 3 points, no CD")
    ap.add_argument("--no-cache", action="store_true", help="rerun every fall instead of reading the run cache")
    ap.add_argument("--cached-only", action="store_true", help="tabulate the cached runs only, run nothing")
    ap.add_argument("--write-doc", action="store_true", help="also replace the table block in docs/cracks.md")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.cd_seeds < 0:
        ap.error("--seeds must be >= 1 and --cd-seeds >= 0")
    if args.write_doc:   # fail before the runs, not after them
        check_block(BEGIN, END, DOC)
    groups = set(args.groups.split(","))
    n, seeds, cd_seeds = scenes.PAPER_N, args.seeds, args.cd_seeds
    points = [p for p in POINTS if p[0] in groups]
    if args.quick:
        n, seeds, cd_seeds = 200, 2, 0
        points = [p for p in POINTS if p[1] in QUICK_POINTS]
    labels = {p[1] for p in POINTS}
    for lab in args.cd_point:
        if lab not in labels:
            ap.error(f"--cd-point {lab!r} is not a point; choose from {sorted(labels)}")
    log = (lambda s: print(s, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    runs = []
    for group, label, pile, sim in points:
        for seed in range(seeds):
            runs.append(cached_run(group, label, pile, sim, seed, "ed", n, T_END, not args.no_cache, log,
                                   not args.cached_only))
    for group, label, pile, sim in POINTS:
        if cd_seeds and (label == "preset (b)" or label in args.cd_point) and not sim:
            for seed in range(cd_seeds):
                runs.append(cached_run(group, label, pile, sim, seed, "cd", n, T_END, not args.no_cache, log,
                                       not args.cached_only))
    runs = [r for r in runs if r is not None]
    rows = summarise(runs)
    with io.atomic_write(os.path.join(args.out, "crack_runs.csv"), "w") as f:
        f.write(_csv([_flat(r) for r in runs], RUN_COLUMNS))
    with io.atomic_write(os.path.join(args.out, "crack_table.csv"), "w") as f:
        f.write(_csv(rows, CSV_COLUMNS))
    text = markdown(rows, runs, n, T_END, seeds)
    with io.atomic_write(os.path.join(args.out, "crack_table.md"), "w") as f:
        f.write(text)
    if args.write_doc:
        write_block(text.split("\n", 2)[2], BEGIN, END, DOC)   # without the title line
    print(text)
    log(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

"""Measure the paper's findings on jaxgran's runs and print the findings table of docs/paper.md.

    python benchmarks/reports/paper_findings.py                       # ED, presets a and b, seeds 0-7
    python benchmarks/reports/paper_findings.py --cd-runs DIR         # also the CD runs that
                                                              # `jaxgran paper --engine cd --out DIR` wrote
    python benchmarks/reports/paper_findings.py --write-docs   # replace the table in docs/paper.md
                                                               # (--write-readme: the old name)

Each row is one run of the paper's pile (1562 spheres, relaxed, bottom removed at
t = 0, 0.1 s, records every 1 ms).  Columns (``jaxgran.observables``):

  v_cm(0.1 s)   mean vertical velocity at the end, m/s (free fall: -0.981);
  crack         first opening spanning the channel, gap >= 0.1 d (``first_crack``):
                time ms @ height mm (spheres below it); "-" if none;
  crack 0.05d   the same with the finer gap 0.05 d;
  N_c peak      largest mean collisions per particle per ms, and when (ms);
  pp jump       max_z pp(z, t) over 5 ms windows, its largest value for t in
                [25, 95] ms over its value at t = 20 ms, and when (ms);
  #371 sticks   episodes of #371 sticking to the right wall (``stick_episodes``):
                count, first start ms, longest ms;
  spin opp.     fraction of touching spinning neighbours with opposite spins at
                the pp peak (``spin_alternation``; uncorrelated: 0.5, the
                triangular lattice's most: 2/3).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

from jaxgran import io, observables as ob, paper, scenes

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from readme_block import FINDINGS_DOC, check_block, write_block  # noqa: E402

BEGIN, END = "<!-- findings:begin -->", "<!-- findings:end -->"
WINDOWS = np.round(np.arange(0.025, 0.0951, 0.005), 6)


def measure(rec, scene) -> dict:
    com = ob.centre_of_mass(rec, scene)
    crack = ob.first_crack(rec, scene, gap=0.1)
    fine = ob.first_crack(rec, scene, gap=0.05)
    nc = ob.collision_rate(rec).mean(axis=1)
    peak = [ob.pressure_profile(rec, t, scene=scene)[1].max() for t in WINDOWS]
    k = int(np.argmax(peak))
    base = ob.pressure_profile(rec, 0.02, scene=scene)[1].max()
    sticks = ob.stick_episodes(rec, scene, scenes.paper_index(scenes.PAPER_TRACKED[0]))
    spin, _ = ob.spin_alternation(rec, scene, float(WINDOWS[k]))
    return dict(v_end=float(com["v_z"][-1]), crack=crack, fine=fine, nc_max=float(nc.max()),
                nc_t=float(rec["t_bins"][int(np.argmax(nc))]), pp_jump=float(peak[k] / base),
                pp_t=float(WINDOWS[k]), sticks=sticks, spin=spin)


def _crack(c):
    return "-" if c is None else f"{c.t * 1e3:.0f} ms @ {c.z * 1e3:.0f} mm ({c.n_below})"


def row(preset, engine, seed, m) -> str:
    st = m["sticks"]
    sticks = (f"{len(st)}, from {st[0][0] * 1e3:.0f}, longest {max(b - a for a, b in st) * 1e3:.0f}"
              if st else "0")
    return (f"| ({preset}) | {engine.upper()} | {seed} | {m['v_end']:.3f} | {_crack(m['crack'])} | "
            f"{_crack(m['fine'])} | {m['nc_max']:.1f} at {m['nc_t'] * 1e3:.0f} | "
            f"{m['pp_jump']:.0f}x at {m['pp_t'] * 1e3:.0f} | {sticks} | {m['spin']:.2f} |")


def table(seeds, cd_runs, log) -> str:
    head = ("| preset | engine | seed | v_cm(0.1 s) m/s | crack (gap 0.1 d) | crack (gap 0.05 d) | "
            "N_c peak /ms at ms | pp jump at ms | #371 sticks | spin opp. |")
    lines = [head, "|" + "---|" * 10]
    for preset in ("a", "b"):
        for seed in range(seeds):
            t0 = time.perf_counter()
            scene, _, _, rec, _ = paper.run(preset, "ed", seed=seed)
            lines.append(row(preset, "ed", seed, measure(rec, scene)))
            log(f"({preset}) ED seed {seed}: {time.perf_counter() - t0:.1f} s")
        for path in sorted(glob.glob(os.path.join(cd_runs, f"run-{preset}-cd.npz"))) if cd_runs else ():
            _, rec, meta = io.load_run(path)
            scene, _, _ = scenes.falling_pile(preset, seed=int(meta["seed"]))
            lines.append(row(preset, "cd", meta["seed"], measure(rec, scene)))
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8, help="ED runs per preset (seeds 0..K-1)")
    ap.add_argument("--cd-runs", metavar="DIR", help="folder with run-<preset>-cd.npz from `jaxgran paper`")
    ap.add_argument("--write-docs", "--write-readme", dest="write_docs", action="store_true",
                    help="replace the table in docs/paper.md (--write-readme: the old name)")
    args = ap.parse_args(argv)
    if args.write_docs:   # fail before the runs, not after them
        check_block(BEGIN, END, FINDINGS_DOC)
    text = table(args.seeds, args.cd_runs, lambda s: print(s, file=sys.stderr))
    print(text)
    if args.write_docs:
        write_block(text, BEGIN, END, FINDINGS_DOC)


if __name__ == "__main__":
    main()

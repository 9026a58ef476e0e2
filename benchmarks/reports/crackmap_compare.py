"""CD against ED on the crack map, member by member (the same piles, the same parameters).

    python benchmarks/reports/crackmap_compare.py ED.npz CD.npz [--write-docs]

ED.npz and CD.npz are the sweeps ``jaxgran crackmap --engine ed|cd --out DIR`` writes
(``DIR/crackmap-<preset>-<engine>.npz``; not committed: 9-18 MB).  Per wall friction mu_w
(over the eps values and seeds of the map) it prints:
- the fall of the centre of mass over the map's horizon, ED and CD;
- the CD - ED difference of that fall, paired on each pile (mean and rms);
- ED's seed spread, the standard deviation of the fall over the seeds of one (mu_w, eps) cell,
  averaged over the cells: what chaos alone separates;
- the mean deceleration / g by both engines, their ratio's range over eps;
- the runs that crack in each engine and in both.
``--write-docs`` puts the table into docs/sweeps.md (between ``<!-- crackmap-compare:begin -->``
and ``<!-- crackmap-compare:end -->``).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

from jaxgran.crackmap import _deceleration  # noqa: E402
from jaxgran.sweeps import SweepResult  # noqa: E402

from readme_block import ROOT, write_block  # noqa: E402

DOC = os.path.join(ROOT, "docs", "sweeps.md")
G = 9.81


def _members(res):
    return list(zip(*(np.asarray(res.coords[k]).tolist() for k in ("mu_wall", "eps", "seed"))))


def table(ed: SweepResult, cd: SweepResult) -> str:
    """The markdown table (see the module docstring)."""
    keys = _members(ed)
    if keys != _members(cd) or not np.allclose(np.asarray(ed.t), np.asarray(cd.t)):
        raise ValueError("the two sweeps do not hold the same members at the same times")
    t = np.asarray(ed.t)
    mu, eps = (np.array([k[i] for k in keys]) for i in (0, 1))
    z = {name: np.asarray(r.observed["com"])[:, :, 1] for name, r in (("ed", ed), ("cd", cd))}
    fall = {k: v[:, 0] - v[:, -1] for k, v in z.items()}
    dec = {k: np.array([_deceleration(t, zz, G) for zz in v]) / G for k, v in z.items()}
    horizon = t[-1] * (1 + 1e-9)
    crack = {name: np.isfinite(tc) & (tc <= horizon)
             for name, tc in (("ed", np.asarray(ed.observed["first_crack"])), ("cd", np.asarray(cd.observed["first_crack"])))}
    rows = ["| μ_w | fall, ED (mm) | fall, CD (mm) | CD − ED, paired: mean / rms (mm) | ED seed spread (mm) "
            "| deceleration / g, ED | CD | CD / ED over ε | cracks ED / CD / both |",
            "|---|---|---|---|---|---|---|---|---|"]
    for m in sorted(set(mu.tolist())):
        s = mu == m
        cells = sorted(set(eps[s].tolist()))
        spread = np.mean([np.std(fall["ed"][s & (eps == e)]) for e in cells])
        diff = fall["cd"][s] - fall["ed"][s]
        ratio = [np.mean(dec["cd"][s & (eps == e)]) / np.mean(dec["ed"][s & (eps == e)]) for e in cells]
        ratio = [r for r in ratio if np.isfinite(r)] if np.mean(dec["ed"][s]) > 1e-3 else []
        rng = f"{min(ratio):.2f}–{max(ratio):.2f}" if ratio else "– (free fall)"
        rows.append(f"| {m:g} | {1e3 * fall['ed'][s].mean():.2f} | {1e3 * fall['cd'][s].mean():.2f} "
                    f"| {1e3 * diff.mean():+.2f} / {1e3 * np.sqrt(np.mean(diff ** 2)):.2f} | {1e3 * spread:.2f} "
                    f"| {dec['ed'][s].mean():.3f} | {dec['cd'][s].mean():.3f} | {rng} "
                    f"| {crack['ed'][s].sum()} / {crack['cd'][s].sum()} / {(crack['ed'] & crack['cd'])[s].sum()} |")
    n = len(keys)
    rows.append(f"| all | | | | | | | | {crack['ed'].sum()} / {crack['cd'].sum()} / "
                f"{(crack['ed'] & crack['cd']).sum()} of {n} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("ed")
    ap.add_argument("cd")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    body = table(SweepResult.from_npz(args.ed), SweepResult.from_npz(args.cd))
    print(body)
    if args.write_docs:
        write_block(body, "<!-- crackmap-compare:begin -->", "<!-- crackmap-compare:end -->", DOC)


if __name__ == "__main__":
    main()

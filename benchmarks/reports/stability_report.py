"""Run the hard cases of ``tests/hard/cases.py`` and print the Stability table of docs/stability.md.

    python benchmarks/reports/stability_report.py            # default cases, float32 and float64
    python benchmarks/reports/stability_report.py --slow     # also the slow job's cases
    python benchmarks/reports/stability_report.py --cases mu_wall_10,eps_0 --precision float64
    python benchmarks/reports/stability_report.py --write-docs     # also replace the table in docs/stability.md

``--write-docs`` (old name ``--write-readme``, still accepted) replaces the text
between ``<!-- stability:begin -->`` and ``<!-- stability:end -->`` in
docs/stability.md (atomically; the markers must be there) with
the table, the command that generated it, the jax version and the run time.

Each case is tried once per precision (the event-driven engine: float64 only).  A
try passes when every check of ``cases.checks`` holds: no NaN/Inf, the energy
bound, the overlap bound and the case's own expectation.  An exception is a
failed try and is named in the table.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests", "hard"))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

import cases  # noqa: E402

from readme_block import STABILITY_DOC, check_block, replace_block, write_block  # noqa: E402

BEGIN, END = "<!-- stability:begin -->", "<!-- stability:end -->"

jax.config.update("jax_numpy_dtype_promotion", "strict")


def try_case(case, precision):
    jax.config.update("jax_enable_x64", precision == "float64")
    t0 = time.perf_counter()
    try:
        res = cases.run(case)
        out = cases.checks(res)
        err = None
    except Exception as e:  # a failed try, reported
        out, err, res = [], f"{type(e).__name__}: {str(e).splitlines()[0][:80]}", None
    finally:
        jax.config.update("jax_enable_x64", False)
    return out, err, time.perf_counter() - t0


def replace_between_markers(text: str, body: str) -> str:
    """``text`` with everything between the stability markers replaced by ``body``."""
    return replace_block(text, body, BEGIN, END)


def write_docs(body: str, path: str = STABILITY_DOC) -> None:
    write_block(body, BEGIN, END, path)


write_readme = write_docs   # the old name


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all non-slow)")
    ap.add_argument("--slow", action="store_true", help="include the slow job's cases")
    ap.add_argument("--precision", choices=("float32", "float64", "both"), default="both")
    ap.add_argument("--write-docs", "--write-readme", dest="write_docs", action="store_true",
                    help="replace the table between the stability markers of docs/stability.md "
                         "(--write-readme: the old name)")
    args = ap.parse_args(argv)
    if args.write_docs:   # fail before the (long) run, not after it
        check_block(BEGIN, END, STABILITY_DOC)
    t_start = time.perf_counter()
    names = args.cases.split(",") if args.cases else [n for n in cases.CASES
                                                       if args.slow or n not in cases.SLOW]
    rows = ["| case | asserts | tried | passing | max overlap / d | energy gain / E_ref | case number | notes |",
            "|---|---|---|---|---|---|---|---|"]
    for name in names:
        case = cases.CASES[name]
        precs = ["float64"] if name in cases.FLOAT64_ONLY else (
            ["float32", "float64"] if args.precision == "both" else [args.precision])
        tried = passing = 0
        ov, gain, num, notes = [], [], [], []
        for p in precs:
            out, err, secs = try_case(case, p)
            tried += 1
            if err:
                notes.append(f"{p}: {err} ({secs:.0f} s)")
                continue
            bad = [what for what, ok, _ in out if not ok]
            passing += not bad
            ov.append(out[2][2])
            gain.append(out[1][2])
            if len(out) > 3:
                num.append(out[3][2])
            if bad:
                notes.append(f"{p} fails: " + "; ".join(bad))
            print(f"  {name} [{p}] {secs:.1f} s: " + ("ok" if not bad else "FAIL " + "; ".join(bad)),
                  file=sys.stderr, flush=True)
        fmt = lambda xs: " / ".join(f"{x:.3g}" for x in xs) or "-"
        claim = case.claim + f"; overlap <= {case.overlap_tol:g} d; energy gain <= {case.energy_tol:g} E_ref"
        rows.append(f"| {name} | {claim} | {tried} | {passing} | {fmt(ov)} | {fmt(gain)} | {fmt(num)} | "
                    f"{'; '.join(notes)} |")
    given = [a for a in (sys.argv[1:] if argv is None else argv) if a not in ("--write-readme", "--write-docs")]
    cmd = " ".join(["python benchmarks/reports/stability_report.py", *given])
    foot = (f"\nNumbers per precision tried (float32 / float64). E_ref = sum m |g| d; no case may contain "
            f"NaN/Inf. Generated by `{cmd} --write-docs` (jax {jax.__version__}, {platform.machine()} "
            f"CPU, {time.perf_counter() - t_start:.0f} s); do not edit by hand.")
    body = "\n".join(rows) + "\n" + foot
    print(body)
    if args.write_docs:
        write_docs(body)
        print(f"wrote the table into {os.path.normpath(STABILITY_DOC)}", file=sys.stderr)


if __name__ == "__main__":
    main()

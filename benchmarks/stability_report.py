"""Run the hard cases of ``tests/hard/cases.py`` and print the README's Stability table.

    python benchmarks/stability_report.py            # default cases, float32 and float64
    python benchmarks/stability_report.py --slow     # also the slow job's cases
    python benchmarks/stability_report.py --cases mu_wall_10,eps_0 --precision float64
    python benchmarks/stability_report.py --write-readme   # also replace the README's table

``--write-readme`` replaces the text between ``<!-- stability:begin -->`` and
``<!-- stability:end -->`` in README.md (atomically; the markers must be there) with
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
import re
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "hard"))

import jax  # noqa: E402

import cases  # noqa: E402

from jaxgran.io import atomic_write  # noqa: E402

README = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "README.md")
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
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    found = pattern.findall(text)
    if len(found) != 1:
        raise ValueError(f"README: expected exactly one {BEGIN} ... {END} block, found {len(found)}")
    return pattern.sub(lambda _: f"{BEGIN}\n{body.rstrip()}\n{END}", text)


def write_readme(body: str, path: str = README) -> None:
    with open(path, encoding="utf-8") as f:
        text = f.read()
    new = replace_between_markers(text, body)
    with atomic_write(path, "w") as f:
        f.write(new)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all non-slow)")
    ap.add_argument("--slow", action="store_true", help="include the slow job's cases")
    ap.add_argument("--precision", choices=("float32", "float64", "both"), default="both")
    ap.add_argument("--write-readme", action="store_true",
                    help="replace the table between the stability markers of README.md")
    args = ap.parse_args(argv)
    if args.write_readme:   # fail before the (long) run, not after it
        with open(README, encoding="utf-8") as f:
            replace_between_markers(f.read(), "")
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
    given = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--write-readme"]
    cmd = " ".join(["python benchmarks/stability_report.py", *given])
    foot = (f"\nNumbers per precision tried (float32 / float64). E_ref = sum m |g| d; no case may contain "
            f"NaN/Inf. Generated by `{cmd} --write-readme` (jax {jax.__version__}, {platform.machine()} "
            f"CPU, {time.perf_counter() - t_start:.0f} s); do not edit by hand.")
    body = "\n".join(rows) + "\n" + foot
    print(body)
    if args.write_readme:
        write_readme(body)
        print(f"wrote the table into {os.path.normpath(README)}", file=sys.stderr)


if __name__ == "__main__":
    main()

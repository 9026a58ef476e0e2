"""What accuracy costs in time: ``jaxgran.accuracy`` (the ``jaxgran accuracy`` command) from the
benchmarks' harness, with its header (device, JAX version, precision, load).

    python benchmarks/bench_accuracy.py [--quick] [--x64] [--cases ball,column] [--no-pile] [--out DIR]

The grid, the cases and their errors are documented in ``jaxgran/accuracy.py`` and
docs/accuracy.md; this script prints the table the command writes.
"""

from __future__ import annotations

from jaxgran import accuracy

from harness import setup


def main():
    def extra(ap):
        ap.add_argument("--cases", default=None, help=f"comma-separated, of {', '.join(accuracy.CASES)}")
        ap.add_argument("--no-pile", action="store_true", help="closed forms only (no ED comparison)")
        ap.add_argument("--out", default="bench-accuracy-out", help="output directory")
    args = setup(__doc__.splitlines()[0], extra)
    cases = args.cases.split(",") if args.cases else None
    accuracy.run(args.out, quick=args.quick, cases=cases, pile=not args.no_pile)
    print(open(f"{args.out}/accuracy-b.md").read())


if __name__ == "__main__":
    main()

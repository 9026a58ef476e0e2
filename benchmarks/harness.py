"""The benchmark harness every script uses: the command line, the header, the timers.

    from harness import setup, compiled, best_time, best_times, first_and_best

``setup`` parses the common options (``--quick``, ``--x64``, plus the script's own),
switches precision and prints ``header()``: device, JAX version, precision, the
machine's load and the date, so that every printed figure says where it came from.
Timers keep compile time apart from run time: ``compiled`` lowers and compiles a
jitted function (its time is the compile time), ``best_time``/``best_times`` time
calls of the compiled executable blocked until ready; ``first_and_best`` does the
same for functions that compile on their first call (``jaxgran.simulate``, numba).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import jax

__all__ = ["setup", "header", "compiled", "best_time", "best_times", "first_and_best"]


def _device_name():
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return dev.platform, dev.device_kind
    info = open("/proc/cpuinfo").read().splitlines() if os.path.exists("/proc/cpuinfo") else []
    model = [ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name")]
    return "cpu", f"{model[0] if model else platform.processor()}, {os.cpu_count()} cores"


def header(precision: str | None = None, engine: str = "jax") -> str:
    """One line: device, JAX version (or the engine's), precision, load average, date."""
    platform_name, name = _device_name()
    if precision is None:
        precision = "float64" if jax.config.jax_enable_x64 else "float32"
    load = " ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    if engine == "numba":
        import numba
        platform_name, versions = "cpu", f"numba {numba.__version__}"
    else:
        versions = f"jax {jax.__version__}"
    return (f"device: {platform_name} ({name}) | {versions} | precision: {precision} | "
            f"load average: {load} | {time.strftime('%Y-%m-%d')}")


def setup(description, extra=None, *, quick=True, x64=True, precision=None, engine="jax", cpu_devices=False):
    """Parse the command line (``--quick``, ``--x64`` unless switched off, plus
    ``extra(parser)``), set the precision and print the header; returns the args.
    ``precision`` fixes what the header says for an engine of its own precision.
    ``cpu_devices``: also ``--cpu-devices N`` (default: one per core), JAX's CPU device
    count, set before its first computation."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    if quick:
        ap.add_argument("--quick", action="store_true", help="a ~20 s run with smaller problems")
    if x64:
        ap.add_argument("--x64", action="store_true", help="float64 (default float32)")
    if extra:
        extra(ap)
    if cpu_devices:
        ap.add_argument("--cpu-devices", type=int, default=os.cpu_count() or 1,
                        help="JAX CPU devices (default: one per core)")
    args = ap.parse_args()
    if cpu_devices:
        jax.config.update("jax_num_cpu_devices", args.cpu_devices)
    if x64:
        jax.config.update("jax_enable_x64", args.x64)
    print(header(precision, engine))
    return args


def compiled(f, *args):
    """(compiled executable, seconds to lower and compile, lowered) of ``jax.jit(f)`` at ``args``."""
    t0 = time.perf_counter()
    lowered = jax.jit(f).lower(*args)
    exe = lowered.compile()
    return exe, time.perf_counter() - t0, lowered


def best_time(f, *args, repeats=5, min_time=0.0, clock=time.perf_counter):
    """Best time of ``f(*args)`` (blocked until ready) over ``repeats`` calls, by ``clock``
    (wall clock; ``time.process_time`` gives this process's CPU time, the robust figure on a
    busy machine).  ``min_time`` > 0 keeps repeating until that much time has been spent."""
    best, spent, k = math.inf, 0.0, 0
    while k < repeats or spent < min_time:
        t0 = clock()
        jax.block_until_ready(f(*args))
        dt = clock() - t0
        best, spent, k = min(best, dt), spent + dt, k + 1
    return best


def best_times(calls, rounds=5, repeats=1, clock=time.perf_counter):
    """Best time of each ``(f, args)`` in ``calls``, timed in interleaved rounds so that
    load changes on a shared machine hit all of them alike."""
    best = [math.inf] * len(calls)
    for _ in range(rounds):
        for k, (f, args) in enumerate(calls):
            best[k] = min(best[k], best_time(f, *args, repeats=repeats, clock=clock))
    return best


def first_and_best(f, *args, repeats=1, clock=time.perf_counter):
    """(seconds of the first call, which compiles, best seconds of ``repeats`` later
    calls, the last result) for a function that compiles on first use."""
    t0 = clock()
    out = jax.block_until_ready(f(*args))
    first = clock() - t0
    best = math.inf
    for _ in range(repeats):
        t0 = clock()
        out = jax.block_until_ready(f(*args))
        best = min(best, clock() - t0)
    return first, best, out

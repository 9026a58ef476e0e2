"""Shared code of the benchmarks: the paper's scene, command-line setup, timing.

The paper's scene (Luding et al. 1996) comes from ``jaxgran.scenes.falling_pile``: glass
spheres of d = 1 mm in a channel of width L = 20.2 d, started on a triangular lattice of
constant a = d (1 + 0.01) (rows of 20 and 19 spheres) with random velocities of rms
0.05 m/s, preset (b) parameters (eps = eps_w = 0.9, mu = mu_w = 0.5, beta0 = 0.2).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import jax
import jax.numpy as jnp

import jaxgran as jg
from jaxgran.scenes import PAPER_N, falling_pile, hex_lattice

D = 1e-3                                     # sphere diameter, m
MASS = 2500.0 * 4 / 3 * math.pi * (D / 2) ** 3  # glass sphere, kg


def setup(description, extra=None):
    """Parse --quick/--x64 (plus ``extra(parser)``), enable x64 if asked, print the header."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="a ~20 s run with smaller problems")
    ap.add_argument("--x64", action="store_true", help="float64 (default float32)")
    if extra:
        extra(ap)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", args.x64)
    dev = jax.devices()[0]
    name = dev.device_kind
    if dev.platform == "cpu":
        info = open("/proc/cpuinfo").read().splitlines() if os.path.exists("/proc/cpuinfo") else []
        model = [ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name")]
        name = f"{model[0] if model else platform.processor()}, {os.cpu_count()} cores"
    print(f"device: {dev.platform} ({name}) | jax {jax.__version__} | "
          f"precision: {'float64' if args.x64 else 'float32'} | {time.strftime('%Y-%m-%d')}")
    return args


def paper_scene(n=PAPER_N, v_rms=0.05, delta=0.01, bottom=True, seed=0, **overrides):
    """(scene, params, state): the paper's pile, preset (b), via ``jaxgran.scenes.falling_pile``:
    n spheres (same 20.2 d channel, more or fewer rows), lattice constant d (1 + delta),
    seeded velocities of rms ``v_rms``, a floor at y = 0 if ``bottom``."""
    return falling_pile("b", n=n, seed=seed, delta=delta, v_rms=v_rms, bottom=bottom, relaxed=False,
                        **overrides)


def column(width, rows):
    """(scene, state): a hexagonal column at rest, ``rows`` rows alternating ``width`` and
    ``width - 1`` touching spheres, between walls x = 0 and x = width d, on a floor at y = 0."""
    n = rows // 2 * (2 * width - 1) + rows % 2 * width
    x = hex_lattice(n, width * D, D, delta=0.0, rows_of=(width, width - 1))
    scene = jg.Scene(radius=jnp.full((n,), D / 2), mass=jnp.full((n,), MASS),
                     walls=jg.Walls(left=0.0, right=width * D, bottom=0.0), gravity=(0.0, -9.81))
    return scene, jg.State(x=jnp.asarray(x), v=jnp.zeros((n, 2)), omega=jnp.zeros(n), t=0.0)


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

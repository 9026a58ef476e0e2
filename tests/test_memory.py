"""Long runs lose nothing: memory does not grow with the number of steps, only with
the number of records asked for."""

import os
import subprocess
import sys

import pytest

# a fresh process: simulate n_steps of a 200-sphere pile on a floor recording n_rec states and
# impulses, then print its peak resident memory (ru_maxrss, KiB on Linux)
PROBE = """
import resource, sys
import jaxgran as jg
from jaxgran.scenes import falling_pile
n_steps, n_rec = int(sys.argv[1]), int(sys.argv[2])
scene, params, state = falling_pile("a", n=200, bottom=True, relaxed=False)
solver = jg.Solver(dt=1e-5, sweeps=2)
every = n_steps // n_rec
_, rec = jg.simulate(scene, params, state, solver, n_steps * solver.dt, record=("states", "impulse"),
                     every=every * solver.dt, chunk_steps=every)
assert rec["x"].shape == (n_rec + 1, 200, 2) and rec["impulse"].shape == (n_rec, 200)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

# Measured (2-core x86, jax 0.10.1, load 6-7): 1000 steps 452/453/454 MiB, 20,000 steps 448 MiB,
# 40,000 and 80,000 steps 445/460 MiB.  MALLOC_ARENA_MAX=1 keeps the spread of one process size
# to a few MiB (without it: 408-510 MiB).  Keeping one state per step would add 4 KiB per step,
# 76 MiB over the extra 19,000 steps, well above the tolerance.
TOLERANCE_MIB = 30


def _peak_mib(n_steps, n_rec):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root, "MALLOC_ARENA_MAX": "1"}
    out = subprocess.run([sys.executable, "-c", PROBE, str(n_steps), str(n_rec)], capture_output=True,
                         text=True, cwd=root, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return int(out.stdout.split()[-1]) / 1024


@pytest.mark.slow   # no cheaper twin: flat memory needs a long run
def test_twenty_times_the_steps_with_the_same_records_needs_no_more_memory():
    short = _peak_mib(1000, 10)
    long = _peak_mib(20000, 10)
    assert long <= short + TOLERANCE_MIB, f"peak memory {long:.0f} MiB after 20,000 steps, {short:.0f} after 1000"

"""The paper's preparation of the initial pile: elastic, smooth relaxation until stationary.

Luding et al. (1996, section 2) let the lattice "relax for a time t_r under
elastic and smooth conditions until the density and energy profiles do not
change any longer", with the bottom in place, ending with an rms velocity of
about 0.05 m/s.  ``relax`` does this with the event-driven engine (a dense
elastic gas is what event-driven dynamics does exactly):

* the dynamics: ``jaxgran.ed.simulate`` with eps = 1 and smooth contacts
  (mu = 0, beta0 = -1) for particles and walls, TC model off (nothing
  dissipates, so nothing collapses);
* the thermostat: every ``segment`` (1 ms) all velocities are rescaled so that
  sqrt(<|v|^2>) = ``v_rms``.  Without it the lattice, built without gravity's
  compression, settles by a few micrometres per row and the released potential
  energy heats the pile from 0.05 to about 0.068 m/s and excites a slow
  breathing mode of the column (period about 40 ms) that an elastic system
  never damps;
* stationarity: over windows of ``window`` (10 ms) the mean number of
  particles per layer of ``dz`` (2 mm, the paper's K(z) layers) and the share
  of the kinetic energy per layer are compared with the previous window; the
  run stops after the first two consecutive windows in which the number
  profile changed by less than ``tol_density`` (L1 norm over layers, relative
  to N; default 0.3/sqrt(N), about three times the window-to-window noise of
  a stationary pile, measured 0.002-0.004 for N = 1562 and 0.01-0.03 for
  N = 120) and the energy shares by less than ``tol_energy`` (L1 norm; 0.1,
  against a noise of 0.04-0.08 at any N), and after at least ``t_min``.
  Not stationary by ``t_max``: ``RuntimeError`` saying so.  The paper's pile
  becomes stationary after 0.1-0.15 s (1.4 million collisions, seconds).

Two choices the paper leaves open are options (``docs/paper-open-choices.md``):
``thermostat=False`` rescales only the initial velocities and then lets the
elastic gas evolve freely (it heats as the lattice settles, see above);
``duration`` relaxes for exactly that time instead of until stationary.

The result is deterministic: the same input state gives the same relaxed
state, bit for bit, on the same machine and numba build.
"""

from __future__ import annotations

import math
import sys
from typing import NamedTuple

import numpy as np

from ._run import check_duration, whole
from ._types import Params, Scene, State

__all__ = ["relax", "RelaxInfo", "SMOOTH_ELASTIC"]

SMOOTH_ELASTIC = Params(eps=1.0, mu=0.0, beta0=-1.0)
"""The relaxation's law: elastic, frictionless, for particles and walls."""


class RelaxInfo(NamedTuple):
    t_relax: float            # s, the relaxation time t_r reached
    v_rms_before_last_rescale: float  # m/s
    density_change: float     # last window's relative L1 change of the number profile
    energy_change: float      # last window's L1 change of the kinetic-energy shares per layer
    n_collisions: int         # pair + wall collisions during the relaxation


def relax(scene: Scene, state: State, *, v_rms: float = 0.05, segment: float = 1e-3,
          window: float = 10e-3, dz: float = 2e-3, tol_density: float | None = None, tol_energy: float = 0.1,
          t_min: float = 0.05, t_max: float = 0.5, thermostat: bool = True, duration: float | None = None,
          progress: bool = False):
    """Relax ``state`` in ``scene`` elastically and smoothly, thermostatted at ``v_rms`` (m/s).

    Returns ``(state, info)``: a ``State`` of float64 NumPy arrays at t = 0
    (the paper's clock starts when the bottom is removed), zero spin, velocities
    with rms exactly ``v_rms``; and a ``RelaxInfo``.  See the module docstring
    for the method.  Times in s, ``dz`` in m.

    ``thermostat=False``: the velocities are scaled to ``v_rms`` once, at the
    start, and the final velocities are those the elastic dynamics left (rms
    in ``info.v_rms_before_last_rescale``).  ``duration`` (s, a whole number
    of ``segment``): relax for exactly this long, no stationarity test
    (``t_min``, ``t_max`` and the tolerances are then unused).
    """
    from . import ed  # numba is loaded only when a relaxation actually runs

    n = np.shape(state.x)[0]
    if tol_density is None:
        tol_density = 0.3 / math.sqrt(n)
    for name, val in (("v_rms", v_rms), ("segment", segment), ("window", window), ("dz", dz),
                      ("tol_density", tol_density), ("tol_energy", tol_energy), ("t_max", t_max)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)) \
                or not (math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {val!r}")
    if not (isinstance(t_min, (int, float, np.floating, np.integer)) and 0 <= t_min <= t_max):
        raise ValueError(f"t_min must lie in [0, t_max = {t_max!r}] s, got {t_min!r}")
    if not isinstance(thermostat, bool):
        raise TypeError(f"thermostat must be True or False, got {thermostat!r}")
    if duration is not None:
        duration = check_duration(duration, "duration")
        if not whole(duration, segment):
            raise ValueError(f"duration = {duration!r} s must be a whole multiple of segment = {segment!r} s")
    per_window = whole(window, segment)
    if not per_window:
        raise ValueError(f"window = {window!r} s must be a whole multiple of segment = {segment!r} s")
    x = np.asarray(state.x, dtype=float)
    v = np.asarray(state.v, dtype=float)
    if not np.any(v):
        raise ValueError("relax needs random velocities to thermalise; state.v is all zero")
    st = State(x=x, v=v * (v_rms / _rms(v)), omega=np.zeros(n), t=0.0)

    lo = float(np.min(x[:, 1])) - dz
    edges = lo + dz * np.arange(int(math.ceil((np.max(x[:, 1]) - lo) / dz)) + 4)
    counts, energies, prev, streak, n_coll = [], [], None, 0, 0
    d_change = e_change = math.inf
    n_segments = int(round((t_max if duration is None else duration) / segment))
    r = v_rms
    for k in range(1, n_segments + 1):
        final, rec = ed.simulate(scene, SMOOTH_ELASTIC, st, k * segment, tc=0.0, record=(), progress=False)
        n_coll += rec["info"]["n_collisions"] + rec["info"]["n_wall_collisions"]
        r = _rms(final.v)
        # without the thermostat the run continues the engine's own event sequence (contacts)
        st = (State(x=final.x, v=final.v * (v_rms / r), omega=np.zeros(n), t=k * segment) if thermostat
              else final)
        if duration is not None:
            if k == n_segments:
                return State(x=st.x, v=st.v, omega=np.zeros(n), t=np.float64(0.0)), \
                    RelaxInfo(k * segment, r, math.nan, math.nan, int(n_coll))
            continue
        z = np.clip(final.x[:, 1], edges[0], edges[-1] - 1e-12)
        counts.append(np.histogram(z, edges)[0])
        energies.append(np.histogram(z, edges, weights=np.sum(final.v ** 2, axis=1))[0])
        if k % per_window:
            continue
        c = np.sum(counts, axis=0)
        e = np.sum(energies, axis=0)
        prof = (c / per_window, e / e.sum())
        counts, energies = [], []
        if prev is not None:
            d_change = float(np.abs(prof[0] - prev[0]).sum() / n)
            e_change = float(np.abs(prof[1] - prev[1]).sum())
            streak = streak + 1 if (d_change < tol_density and e_change < tol_energy) else 0
        prev = prof
        if progress:
            # the first window has no predecessor to compare its profiles with
            change = (f"density change {d_change:.4f} (stationary below {tol_density:.4f}), energy change "
                      f"{e_change:.3f} (below {tol_energy:.3f}), {streak}/2 stationary windows"
                      if math.isfinite(d_change) else
                      f"first {window * 1e3:g} ms window: density and energy profiles recorded, "
                      "changes follow from the next window on")
            print(f"\rrelaxing the pile: t = {k * segment * 1e3:6.1f} of at least {t_min * 1e3:g} ms, {change}",
                  end="", flush=True, file=sys.stderr)
        if streak >= 2 and k * segment >= t_min - 1e-12:
            if progress:
                print(file=sys.stderr)
            info = RelaxInfo(k * segment, r, d_change, e_change, int(n_coll))
            return State(x=st.x, v=st.v, omega=np.zeros(n), t=np.float64(0.0)), info
    raise RuntimeError(
        f"relaxation not stationary after t_max = {t_max!r} s: last window's density change {d_change:.4f} "
        f"(tol_density {tol_density}), energy change {e_change:.3f} (tol_energy {tol_energy}); "
        "raise t_max or the tolerances")


def _rms(v):
    return float(np.sqrt(np.mean(np.sum(np.asarray(v) ** 2, axis=1))))

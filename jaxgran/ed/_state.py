"""``EDState``: everything the event-driven engine needs to continue a run exactly.

Plain NumPy arrays and Python scalars, no numba: a checkpoint can be read, and
written, without the engine (``jaxgran.ed._state`` does not import it).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Tuple

from .._types import pytree_dataclass, static

__all__ = ["EDState"]


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class EDState:
    """The event-driven engine's state at time ``t``, as ``State.contacts``.

    ``jaxgran.ed.simulate`` returns it in ``final_state.contacts`` and, given a
    State whose ``contacts`` is an EDState, continues the event sequence from
    it instead of predicting every event afresh.  Particles are updated lazily
    (Lubachevsky): each row is stored at its own time ``t_local``, the time of
    its last event.

    Static (Python scalars, hashable): ``n`` particles, ``cell_size`` (m),
    the cell table's ``mask`` and ``shift`` (``_cells``), and the scene it
    was predicted for: ``gravity`` (m/s^2) and ``walls`` (left, right, bottom,
    top positions in m, None where absent).

    Data (NumPy arrays; per particle unless noted):
      t ()                   time of the checkpoint, s;
      x (N, 2), v (N, 2)     position (m) and velocity (m/s) at t_local;
      t_local (N,)           the particle's own time, s (<= t);
      omega (N,)             spin at t_local, rad/s;
      accel (N, 3)           acceleration (m/s^2, x and y) and spin rate (rad/s^2)
                             from t_local on: gravity and 0 in flight, those of
                             rolling or sliding in a resting contact;
      rest (N,) int          resting contact: -1 none, w (0..3: left, right,
                             bottom, top) rolling or smooth on wall w, w + 4
                             sliding on it (docs/ed-resting.md);
      radius (N,)            m, the radii the events were predicted with;
      cell (N, 2) int        the particle's cell (changed by crossing events,
                             so not always floor(x / cell_size) to the last bit);
      head (B,) int, next (N,) int, prev (N,) int
                             the cell table's doubly linked lists, whose order
                             is the order in which a prediction meets neighbours;
      event_t (N + 1,)       the time of each particle's queued event, s
                             (entry N is a sentinel, inf);
      event_code (N,) int    its partner (>= 0), wall (-1..-4), cell crossing
                             (-5..-8), none (-9) or the end of a slide (-10);
      event_count (N,) int   the partner's collision count when it was
                             predicted (a mismatch makes it stale);
      count (N,) int         collisions of each particle (and ends of slides);
      last_partner (N,) int  the partner code of its last collision (-9: none);
      last_time (N,)         the time of its last collision, s (-inf: none;
                             the TC model reads it);
      streak (N,) int        its run of collisions closer than min_dt;
      loop (2,)              events in a row at one time, and that time, s
                             (the stalled-loop guard).
    """

    t: Any
    x: Any
    v: Any
    t_local: Any
    omega: Any
    accel: Any
    rest: Any
    radius: Any
    cell: Any
    head: Any
    next: Any
    prev: Any
    event_t: Any
    event_code: Any
    event_count: Any
    count: Any
    last_partner: Any
    last_time: Any
    streak: Any
    loop: Any
    n: int = static()
    cell_size: float = static()
    mask: int = static()
    shift: int = static()
    gravity: Tuple[float, float] = static()
    walls: Tuple[Optional[float], ...] = static()

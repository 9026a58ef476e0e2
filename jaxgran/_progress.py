"""Progress bars for both engines, advanced from the Python loop over chunks.

A bar is ``tqdm.auto``: a notebook widget in Jupyter, text on stderr elsewhere.
It never uses ``jax.debug.callback`` (which would fire once per batch member
under ``vmap``): the engines call ``update`` between compiled chunks (CD) or
event-loop windows (ED), and ``Pacer`` sizes those so that each takes about a
second of wall time.
"""

from __future__ import annotations

import math
import time

__all__ = ["bar", "Pacer", "SHOW_AFTER_S", "TARGET_S"]

SHOW_AFTER_S = 2.0
"""With ``progress=None`` a bar appears once a run has taken this long (s)."""

TARGET_S = 1.0
"""Wall time (s) a chunk should take, so that a bar moves about once a second."""


class _Silent:
    def update(self, n=1):
        pass

    def set_postfix_str(self, s):
        pass

    def close(self):
        pass


def bar(total, progress, *, desc, unit, unit_scale=False):
    """A bar over ``total`` units: ``progress`` True (shown at once), None (shown
    after ``SHOW_AFTER_S``) or False (nothing)."""
    if progress is False or total <= 0:
        return _Silent()
    if progress is not None and progress is not True:
        raise TypeError(f"progress must be True, False or None, got {progress!r}")
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, unit=unit, delay=0.0 if progress else SHOW_AFTER_S,
                unit_scale=unit_scale, mininterval=0.5, dynamic_ncols=True)


class Pacer:
    """Chunk lengths, in whole units (recording intervals, output windows), that
    take about ``TARGET_S`` of wall time each.

    ``first``: the first chunk's length.  ``compiles``: a chunk of a new length
    costs a compilation (CD: the scan length is static), so the length changes
    at most once, from the first chunk timed without compilation, and only when
    the rest of the run is long enough (three compilations) to pay for it, and
    only for a chunk over 2 s or under 1/8 s; the new length is ``first`` times
    a power of two.  Without (ED), every chunk
    re-sizes the next.  ``fixed``: never change (the user chose the length).
    """

    def __init__(self, first: int, *, compiles: bool, fixed: bool = False, target: float = TARGET_S):
        self.size, self.compiles, self.fixed, self.target = max(1, int(first)), compiles, fixed, target
        self._timed = {}        # chunk length -> wall time of its first run (compilation included)
        self._changed = False
        self._t = None

    def start(self):
        self._t = time.perf_counter()

    def done(self, units: int, remaining: int):
        """A chunk of ``units`` just finished (``start`` was called before it)."""
        if self._t is None:
            return
        seconds = time.perf_counter() - self._t
        if self.fixed or units != self.size or seconds <= 0:
            return
        if not self.compiles:
            self.size = max(1, int(units * self.target / seconds))
            return
        if units not in self._timed:   # its first run compiled it
            self._timed[units] = seconds
            return
        if self._changed:
            return
        per_unit = seconds / units
        compile_s = max(self._timed[units] - seconds, 0.0)
        # a compilation costs seconds: shrink a chunk that keeps the bar still for over 2 s, grow
        # one only when it is so short (< 1/8 s) that the per-chunk overhead starts to show
        if self.target / 8 <= seconds <= 2 * self.target:
            return
        factor = 2.0 ** round(math.log2(self.target / seconds))
        if factor != 1 and remaining * per_unit > 3 * compile_s:
            self.size = max(1, int(self.size * factor))
            self._changed = True

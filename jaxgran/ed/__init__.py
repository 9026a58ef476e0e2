"""Event-driven (ED) reference engine: exact hard-sphere dynamics, one event at a time.

Disks fly on parabolas under gravity between instantaneous collisions with each
other and with flat walls, resolved by the paper's law (``jaxgran.collision``),
with the TC model (Luding & McNamara 1998) against inelastic collapse.  NumPy
and numba, float64, one parameter set per run.

    final, records = jaxgran.ed.simulate(scene, params, state, t_end, every=1e-3,
                                         record=("states", "impacts"))

numba is imported on first use of an engine name (``simulate``, ``collide``, the
errors), so that ``EDState``, the engine's checkpoint, loads without it.  ``RECORDS``
is ``jaxgran._run.RECORDABLE``, the same as ``jaxgran.RECORDABLE``: both engines
record those names into the same layout.
"""

from .._run import RECORDABLE as RECORDS
from ._state import EDState

__all__ = ["simulate", "sweep", "collide", "EDState", "InelasticCollapseError", "EventLimitError", "RECORDS"]

_ENGINE = {"simulate": "._simulate", "InelasticCollapseError": "._simulate", "EventLimitError": "._simulate",
           "collide": "._law", "sweep": "._sweep"}


def __getattr__(name):
    if name in _ENGINE:
        import importlib
        value = getattr(importlib.import_module(_ENGINE[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))

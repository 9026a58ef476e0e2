"""Saving and loading runs and checkpoints: NumPy ``.npz`` files written
atomically, no pickle.  ``export_vtk`` (ParaView) and ``export_xyz`` (OVITO)
write a run for the standard viewers (``jaxgran/_export.py``).

A *run file* (``save_run``/``load_run``) holds the final ``State`` (x, v, omega,
t; the contact cache is not saved -- ``jaxgran.simulate`` rebuilds it), the
``records`` dict returned by ``jaxgran.simulate`` (nested dicts such as
``records["info"]`` included) and a JSON-serialisable ``meta`` dict.

A *checkpoint* (``save_checkpoint``/``load_checkpoint``) holds a ``State``
*with* its ``contacts`` (the CD engine's ``ContactCache``: neighbour list,
colouring, warm-start impulses, ...; or another engine's checkpoint dataclass;
or None) and ``meta``: enough to resume ``jaxgran.simulate`` bit for bit.

Inside the archive:

  ``state/x``, ``state/v``, ``state/omega``, ``state/t``  the state;
  ``contacts/<field>``   the data fields of ``state.contacts`` (checkpoints);
  ``records/<key>`` and ``records/<key>/<subkey>``        the records, nested
                                                           dicts flattened with "/";
  ``__meta__``     the meta dict as a JSON string (a 0-d unicode array);
  ``__layout__``   a JSON string: format version, the file's kind ("run" or
                   "checkpoint"), which leaves were Python scalars (restored as
                   int/float/bool), NumPy scalars, JAX arrays, None or empty
                   dicts, and for checkpoints the contacts' type name (looked up
                   in ``CONTACT_TYPES``) and static fields (as JSON).

Every entry is a plain numeric or unicode array, so ``np.load(path,
allow_pickle=False)`` reads it.  Writes go to a temporary file in the target
directory, are flushed and fsynced, then moved over the target with
``os.replace``: a crash or error mid-write leaves the old file (if any) intact
and no partial file behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import os
import sys
import tempfile
from typing import Any

import numpy as np

__all__ = ["save_run", "load_run", "save_checkpoint", "load_checkpoint", "CONTACT_TYPES",
           "atomic_savefig", "atomic_write", "export_vtk", "export_xyz"]

# What ``State.contacts`` may hold in a checkpoint: type name -> "module:Class",
# imported only when a file holding it is loaded (a CD checkpoint never imports numba).
CONTACT_TYPES = {
    "ContactCache": "jaxgran._contacts:ContactCache",
    "EDState": "jaxgran.ed._state:EDState",
}

FORMAT_VERSION = 1
_META, _LAYOUT = "__meta__", "__layout__"
_STATE_FIELDS = ("x", "v", "omega", "t")


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file next to ``path``; on success fsync it and
    ``os.replace`` it onto ``path``; on error delete it (``path`` untouched).
    The directory is created if missing."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(directory):
    # make the rename itself durable (POSIX); not possible everywhere (Windows)
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray) or hasattr(o, "__array__"):
        return np.asarray(o).tolist()
    raise TypeError(f"meta: object of type {type(o).__name__} is not JSON serialisable")


def _flatten(prefix, obj, arrays, layout):
    if isinstance(obj, dict):
        if not obj:
            layout["empty"].append(prefix)
        for key, val in obj.items():
            if not isinstance(key, str):
                raise TypeError(f"{prefix}: keys must be strings, got {key!r} under {prefix!r}")
            if "/" in key or key.startswith("__") or not key:
                raise ValueError(f"{prefix}: key {key!r} under {prefix!r} may not be empty, contain '/' "
                                 "or start with '__'")
            _flatten(f"{prefix}/{key}", val, arrays, layout)
        return
    if obj is None:
        layout["none"].append(prefix)
        return
    if isinstance(obj, np.generic):       # before float: np.float64 is a float subclass
        layout["np_scalars"].append(prefix)
    elif isinstance(obj, (bool, int, float)):
        layout["scalars"][prefix] = next(t.__name__ for t in (bool, int, float) if isinstance(obj, t))
    elif "jax" in sys.modules and isinstance(obj, sys.modules["jax"].Array):
        layout["jax"].append(prefix)
    arr = np.asarray(obj)
    if arr.dtype == object:
        raise TypeError(f"{prefix!r} is not a numeric or string array (got {type(obj).__name__}); "
                        "it cannot be saved without pickle")
    arrays[prefix] = arr


def _new_layout(kind):
    return {"format": FORMAT_VERSION, "kind": kind, "scalars": {}, "np_scalars": [], "jax": [],
            "empty": [], "none": []}


def _unflatten(data, layout, prefix):
    """Pop the entries under ``prefix`` from ``data`` and return them as the nested
    dict ``_flatten`` was given, with every leaf's original kind restored."""
    root: dict[str, Any] = {}

    def put(key, val):
        parts = key.split("/")[1:]
        node = root
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        if parts:
            node[parts[-1]] = val

    mine = lambda key: key.startswith(prefix + "/")
    casts = {"bool": bool, "int": int, "float": float}
    np_scalars, jax_arrays = set(layout.get("np_scalars", ())), set(layout.get("jax", ()))
    for key in filter(mine, layout["empty"]):
        put(key, {})
    for key in filter(mine, layout["none"]):
        put(key, None)
    for key in [k for k in data if mine(k)]:
        val = data.pop(key)
        typ = layout["scalars"].get(key)
        if typ:
            val = casts[typ](val.item())
        elif key in np_scalars:
            val = val[()]
        elif key in jax_arrays:
            import jax.numpy as jnp
            val = jnp.asarray(val)
        put(key, val)
    return root


def _flatten_state(state, arrays, layout):
    _flatten("state", {f: getattr(state, f) for f in _STATE_FIELDS}, arrays, layout)


def _write(path, arrays, layout, meta):
    meta = {} if meta is None else meta
    if not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict or None, got {type(meta).__name__}")
    arrays[_META] = np.array(json.dumps(meta, default=_json_default, allow_nan=True))
    arrays[_LAYOUT] = np.array(json.dumps(layout))
    with atomic_write(path) as f:
        np.savez(f, **arrays)
    return path


def _read(path, kind):
    with np.load(os.fspath(path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if _LAYOUT not in data or _META not in data:
        raise ValueError(f"{path}: not a jaxgran file (no {_LAYOUT}/{_META} entries)")
    layout = json.loads(str(data.pop(_LAYOUT)))
    if layout.get("format") != FORMAT_VERSION:
        raise ValueError(f"{path}: file format {layout.get('format')!r}, this jaxgran reads {FORMAT_VERSION}")
    found = layout.get("kind", "run")
    if found != kind:
        reader = {"run": "load_run", "checkpoint": "load_checkpoint"}.get(found, "?")
        raise ValueError(f"{path}: a jaxgran {found} file, not a {kind} file (read it with jaxgran.io.{reader})")
    meta = json.loads(str(data.pop(_META)))
    return data, layout, meta


def save_run(path, final_state, records, meta: dict | None = None) -> str:
    """Write ``final_state``, ``records`` and ``meta`` to the ``.npz`` file ``path``
    atomically (see the module docstring).  Returns the path written.

    ``final_state``: a ``jaxgran.State`` (or None to save records only);
    ``records``: a dict of arrays, Python scalars and nested such dicts (the
    output of ``jaxgran.simulate``); ``meta``: a JSON-serialisable dict (NumPy
    scalars and arrays are converted to lists/numbers).
    """
    path = os.fspath(path)
    if not isinstance(records, dict):
        raise TypeError(f"records must be a dict, got {type(records).__name__}")
    if meta is not None and not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict or None, got {type(meta).__name__}")
    arrays: dict[str, np.ndarray] = {}
    layout = {**_new_layout("run"), "state": final_state is not None}
    if final_state is not None:
        _flatten_state(final_state, arrays, layout)
    _flatten("records", records, arrays, layout)
    return _write(path, arrays, layout, meta)


def load_run(path):
    """Read a file written by ``save_run``: ``(state, records, meta)``.

    ``state`` is a ``jaxgran.State`` (contacts None) whose fields come back as
    they were saved (JAX arrays as JAX arrays, NumPy as NumPy; files of older
    versions: all ``jnp``), or None if none was saved; ``records`` has the nesting and the Python scalar types
    it was saved with; ``meta`` is the decoded JSON dict.  Uses
    ``np.load(allow_pickle=False)``.
    """
    data, layout, meta = _read(path, "run")
    state = _load_state(data, layout) if layout["state"] else None
    records = _unflatten(data, layout, "records")
    _no_leftovers(path, data)
    return state, records, meta


def _load_state(data, layout, contacts=None):
    import jax.numpy as jnp
    from ._types import State

    f = _unflatten(data, layout, "state")
    if "jax" not in layout:   # files written before leaf kinds were recorded: all jnp
        f = {k: jnp.asarray(v) for k, v in f.items()}
    return State(x=f["x"], v=f["v"], omega=f["omega"], t=f["t"], contacts=contacts)


def _no_leftovers(path, data):
    if data:
        raise ValueError(f"{path}: unexpected entries {sorted(data)}")


def _type_name(obj):
    return f"{type(obj).__module__}:{type(obj).__qualname__}"


def save_checkpoint(path, state, meta: dict | None = None) -> str:
    """Write ``state`` *with* ``state.contacts`` and ``meta`` to the ``.npz`` file
    ``path`` atomically; returns the path written.

    ``jaxgran.simulate`` resumed from ``load_checkpoint(path)[0]`` continues the
    run bit for bit (same dt, device and jax version; see ``simulate``).
    ``state.contacts`` may be None or an instance of a type in
    ``CONTACT_TYPES``: its data fields are saved as arrays (JAX arrays come back
    as JAX arrays, NumPy as NumPy, Python and NumPy scalars as such), its static
    fields (``metadata={'static': True}``) as JSON in the layout.
    """
    from ._types import State

    path = os.fspath(path)
    if not isinstance(state, State):
        raise TypeError(f"state must be a jaxgran.State, got {type(state).__name__}")
    if meta is not None and not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict or None, got {type(meta).__name__}")
    arrays: dict[str, np.ndarray] = {}
    layout = _new_layout("checkpoint")
    _flatten_state(state, arrays, layout)
    c = state.contacts
    if c is None:
        layout["contacts"] = None
    else:
        name = type(c).__name__
        if CONTACT_TYPES.get(name) != _type_name(c) or not dataclasses.is_dataclass(c):
            raise TypeError(f"state.contacts: cannot checkpoint a {_type_name(c)}; known types: "
                            f"{sorted(CONTACT_TYPES.values())}")
        fields = dataclasses.fields(c)
        static = {f.name: getattr(c, f.name) for f in fields if f.metadata.get("static", False)}
        data = {f.name: getattr(c, f.name) for f in fields if not f.metadata.get("static", False)}
        try:
            json.dumps(static, allow_nan=True)
        except TypeError as e:
            raise TypeError(f"state.contacts: static fields of {name} must be JSON values ({e})") from None
        layout["contacts"] = {"type": name, "static": static, "fields": sorted(data)}
        _flatten("contacts", data, arrays, layout)
    return _write(path, arrays, layout, meta)


def load_checkpoint(path):
    """Read a file written by ``save_checkpoint``: ``(state, meta)``.

    ``state.contacts`` is rebuilt as the type it was saved as (imported from
    ``CONTACT_TYPES`` only now); static fields saved as JSON lists come back as
    tuples.  Raises ValueError for an unknown contacts type, and for a file
    holding float64/int64 JAX arrays read with ``jax_enable_x64`` off (they
    would be rounded, so the run would not resume bit for bit).  Uses
    ``np.load(allow_pickle=False)``.
    """
    data, layout, meta = _read(path, "checkpoint")
    wide = [k for k in layout["jax"] if data[k].dtype in (np.float64, np.int64, np.complex128)]
    if wide:
        import jax
        if not jax.config.jax_enable_x64:
            raise ValueError(f"{path}: holds 64-bit arrays ({', '.join(wide[:3])}, ...) but jax_enable_x64 is "
                             "off; enable it (jax.config.update('jax_enable_x64', True)) to resume this run")
    spec = layout["contacts"]
    contacts = None
    if spec is not None:
        name = spec["type"]
        if name not in CONTACT_TYPES:
            raise ValueError(f"{path}: unknown contacts type {name!r}; known: {sorted(CONTACT_TYPES)}")
        module, cls_name = CONTACT_TYPES[name].split(":")
        cls = getattr(importlib.import_module(module), cls_name)
        fields = _unflatten(data, layout, "contacts")
        static = {k: tuple(v) if isinstance(v, list) else v for k, v in spec["static"].items()}
        want = {f.name for f in dataclasses.fields(cls)}
        if want != set(fields) | set(static):
            raise ValueError(f"{path}: contacts of type {name} saved with fields "
                             f"{sorted(set(fields) | set(static))}, this jaxgran's {name} has {sorted(want)}")
        contacts = cls(**fields, **static)
    state = _load_state(data, layout, contacts)
    _no_leftovers(path, data)
    return state, meta


def atomic_savefig(fig, path, **savefig_kw) -> str:
    """``fig.savefig`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    The format comes from ``savefig_kw['format']`` or the file's suffix (PNG if
    none).  The directory is created if missing.  Returns the path written.
    """
    path = os.fspath(path)
    fmt = savefig_kw.pop("format", None) or (os.path.splitext(path)[1][1:].lower() or "png")
    with atomic_write(path) as f:
        fig.savefig(f, format=fmt, **savefig_kw)
    return path


# the viewers' formats (ParaView, OVITO) live in their own module; it uses atomic_write above
from ._export import export_vtk, export_xyz  # noqa: E402

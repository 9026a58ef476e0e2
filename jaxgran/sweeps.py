"""Batched parameter sweeps: a grid of parameters (and seeds) run as one compiled
contact-dynamics program, its members shared out over every device (vmapped, or mapped
on CPU devices that have no spare cores for the members' threads: ``auto_batching``).

    params, coords = jaxgran.grid(mu_wall=[0, 0.5, 1], eps=[0.8, 0.9])
    res = jaxgran.sweep(scene, (params, coords), state, jaxgran.Solver(), 0.02,
                        observe=("com", "first_crack"), every=1e-3)
    res.sel(mu_wall=0.5, eps=0.9).observed["com"]

The event-driven engine's ``jaxgran.ed.sweep`` takes the same arguments (no
solver) and returns the same ``SweepResult``.  See docs/sweeps.md.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import _native, _progress, _run
from ._accuracy import warn_if_inaccurate
from ._active import dense_if_transformed
from ._contacts import describe_overflow
from ._rollout import rollout
from ._simulate import ContactOverflowError
from ._step import allocate_members, friction_on, init_contacts
from ._types import Params, Scene, Solver, State
from ._validate import check_t_end, prepare
from .cracks import first_crack

__all__ = ["grid", "sweep", "SweepResult", "OBSERVABLES", "seed_states", "observe_records", "batch_size",
           "member_params", "batch_members", "normalise_observe", "record_for", "auto_batching"]

PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(Params))

OBSERVABLES = ("states", "com", "wall_impulse", "impacts", "impulse", "first_crack")
"""What a sweep can keep per member (``observe=``):

  "states"        x (B, K+1, N, 2), v (B, K+1, N, 2), omega (B, K+1, N) at the output times
  "com"           the mass-weighted centre of mass (B, K+1, 2), m
  "wall_impulse"  impulse on each wall per interval (B, K, 4, 2), kg m/s (left, right, bottom, top)
  "impacts", "impulse"  per-particle counts / sums of |dP_n| per interval (B, K, N)
  "first_crack"   time of the first crack across the pile (B,), s; NaN where none opened
                  (``jaxgran.cracks.first_crack`` on the states at every output time)
"""


# ---------------------------------------------------------------------------------------------- grid

def grid(base: Params | None = None, **values):
    """The outer product of named value lists: ``(params, coords)``.

    ``grid(mu=[0, .25, .5, 1], eps=[.8, .9])`` gives a ``Params`` whose leaves
    are arrays of one batch axis of B = 4 x 2 = 8 members (the last name varies
    fastest) and ``coords``, a dict name -> (B,) float64 array of each member's
    values.  Fields not named take ``base``'s values (default: ``Params()``'s
    defaults), broadcast to B.  As in ``Params``, a particle value also sets its
    wall value unless that is named too: ``mu`` alone sets ``mu_wall``, ``eps``
    sets ``eps_wall``, ``beta0`` sets ``beta0_wall``.  Names must be ``Params``
    fields, each with a non-empty list of numbers in its range; anything else is
    a ValueError (TypeError for a non-number) that names it.
    """
    if base is None:
        base = Params()
    if not isinstance(base, Params):
        raise TypeError(f"base must be a jaxgran.Params, got {type(base).__name__}")
    if not values:
        raise ValueError(f"grid needs at least one named value list; names are {PARAM_FIELDS}")
    bad = [k for k in values if k not in PARAM_FIELDS]
    if bad:
        raise ValueError(f"grid: unknown parameter name(s) {bad}; choose from {PARAM_FIELDS}")
    lists = {}
    for name, vals in values.items():
        arr = np.atleast_1d(np.asarray(vals, dtype=object))
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"grid: {name} must be a non-empty 1-D list of numbers, got {vals!r}")
        for v in arr:
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise TypeError(f"grid: {name} holds {v!r}, not a number")
            try:
                Params(**{name: float(v)})
            except ValueError as e:
                raise ValueError(f"grid: {name} = {v!r} is out of range ({e})") from None
        lists[name] = np.asarray(arr, np.float64)
    mesh = np.meshgrid(*lists.values(), indexing="ij")
    coords = {name: m.reshape(-1) for name, m in zip(lists, mesh)}
    b = next(iter(coords.values())).shape[0]
    fields = {}
    for f in PARAM_FIELDS:
        if f in coords:
            fields[f] = coords[f].copy()
        elif f.endswith("_wall") and f[:-5] in coords:
            fields[f] = coords[f[:-5]].copy()
        else:
            fields[f] = np.full(b, float(np.asarray(getattr(base, f))))
    return Params(**fields), coords


def batch_size(params: Params) -> int:
    """The batch size of a Params (1 when every leaf is a scalar); ValueError for leaves
    of more than one axis or of different lengths, naming them."""
    sizes = {}
    for f in PARAM_FIELDS:
        shape = np.shape(getattr(params, f))
        if len(shape) > 1:
            raise ValueError(f"params.{f} has shape {shape}: a sweep takes scalars or one batch axis")
        if shape:
            sizes[f] = shape[0]
    if len(set(sizes.values())) > 1:
        raise ValueError(f"params leaves have different batch sizes: {sizes}")
    return next(iter(sizes.values()), 1)


def member_params(params: Params, b: int) -> Params:
    """Member ``b`` of a batched Params, as Python floats."""
    return Params(**{f: float(np.asarray(getattr(params, f)).reshape(-1)[b] if np.ndim(getattr(params, f))
                                else getattr(params, f)) for f in PARAM_FIELDS})


def _params_and_coords(params):
    """(batched Params with every leaf (P,), coords) from a Params or a ``grid`` result."""
    coords = None
    if isinstance(params, tuple) and len(params) == 2 and isinstance(params[0], Params):
        params, coords = params
        coords = {k: np.asarray(v, np.float64) for k, v in dict(coords).items()}
    if not isinstance(params, Params):
        raise TypeError(f"params must be a jaxgran.Params or the (params, coords) of jaxgran.grid, "
                        f"got {type(params).__name__}")
    p = batch_size(params)
    if coords is None:
        coords = {f: np.asarray(getattr(params, f), np.float64) for f in PARAM_FIELDS
                  if np.ndim(getattr(params, f)) == 1}
    for k, v in coords.items():
        if v.shape != (p,):
            raise ValueError(f"coords[{k!r}] has shape {v.shape}, the params batch is {p}")
    leaves = {f: np.broadcast_to(np.asarray(getattr(params, f), np.float64), (p,)) for f in PARAM_FIELDS}
    return leaves, coords, p


# ---------------------------------------------------------------------------------------------- seeds

def seed_states(seeds, preset: str = "b", **falling_pile_kw) -> State:
    """Initial states of ``jaxgran.scenes.falling_pile(preset, seed=k, **kw)`` for each
    k in ``seeds``, stacked (leading axis len(seeds)): the ``state`` to pass with
    ``sweep(..., seeds=seeds)``."""
    from .scenes import falling_pile
    seeds = _seed_list(seeds)
    states = [falling_pile(preset, seed=k, **falling_pile_kw)[2] for k in seeds]
    return _stack_states(states)


def _seed_list(seeds):
    out = list(np.atleast_1d(np.asarray(seeds, dtype=object)))
    if not out:
        raise ValueError("seeds must be a non-empty sequence of ints")
    for k in out:
        if isinstance(k, bool) or not isinstance(k, numbers.Integral):
            raise TypeError(f"seeds must be ints, got {k!r}")
    return [int(k) for k in out]


def _stack_states(states):
    return State(x=np.stack([np.asarray(s.x) for s in states]), v=np.stack([np.asarray(s.v) for s in states]),
                 omega=np.stack([np.asarray(s.omega) for s in states]),
                 t=np.stack([np.asarray(s.t, np.float64) for s in states]))


def batch_members(params, state, seeds):
    """The members of a sweep (both engines'): (param leaves {field: (B,)}, coords
    {name: (B,)}, (x, v, omega, t) with leading axis B as NumPy, B).  The params
    batch, times the seeds (seed varies fastest) when seeds are given."""
    leaves, coords, p = _params_and_coords(params)
    if not isinstance(state, State):
        raise TypeError(f"state must be a jaxgran.State, got {type(state).__name__}")
    x = np.asarray(state.x)
    if seeds is None:
        if x.ndim == 2:
            s = 1
            xs, vs, ws = x[None], np.asarray(state.v)[None], np.asarray(state.omega)[None]
            ts = np.asarray(state.t, np.float64).reshape(1)
        else:
            raise ValueError(f"state.x has shape {x.shape}: a stacked State needs seeds= (one seed per state)")
    else:
        seeds = _seed_list(seeds)
        s = len(seeds)
        if x.ndim != 3 or x.shape[0] != s:
            raise ValueError(f"seeds has {s} entries but state.x has shape {x.shape}: pass a stacked State "
                             f"of {s} members (jaxgran.sweeps.seed_states)")
        xs, vs, ws = x, np.asarray(state.v), np.asarray(state.omega)
        ts = np.broadcast_to(np.asarray(state.t, np.float64), (s,))
    b = p * s
    leaves = {f: np.repeat(v, s) for f, v in leaves.items()}
    coords = {k: np.repeat(v, s) for k, v in coords.items()}
    if seeds is not None:
        coords["seed"] = np.tile(np.asarray(seeds, np.int64), p)
    tile = lambda a: np.tile(a, (p,) + (1,) * (a.ndim - 1))
    return leaves, coords, (tile(xs), tile(vs), tile(ws), np.tile(ts, p)), b


# ---------------------------------------------------------------------------------------------- observe

def normalise_observe(observe):
    """``observe`` as a sorted tuple of ``OBSERVABLES`` names; ValueError naming unknown ones."""
    observe = _run.name_tuple(observe, "observe")
    bad = [o for o in observe if o not in OBSERVABLES]
    if bad:
        raise ValueError(f"unknown observable(s) {bad}; choose from {OBSERVABLES}")
    if not observe:
        raise ValueError(f"observe is empty; choose from {OBSERVABLES}")
    return tuple(sorted(set(observe)))


def record_for(observe):
    """The run records (``record=`` names) a set of observables needs."""
    rec = {o for o in observe if o in ("wall_impulse", "impacts", "impulse")}
    if {"states", "com", "first_crack"} & set(observe):
        rec.add("states")
    return tuple(sorted(rec))


def observe_records(records, scene, observe) -> dict:
    """One member's observables (see ``OBSERVABLES``) from one run's records."""
    out = {}
    if "states" in observe:
        out.update(x=records["x"], v=records["v"], omega=records["omega"])
    if "com" in observe:
        m = np.asarray(scene.mass, float)
        out["com"] = np.einsum("kni,n->ki", np.asarray(records["x"], float), m / m.sum())
    for key in ("wall_impulse", "impacts", "impulse"):
        if key in observe:
            out[key] = records[key]
    if "first_crack" in observe:
        c = first_crack({"x": records["x"], "t": records["t"]}, scene)
        out["first_crack"] = np.float64(np.nan if c is None else c.t)
    return out


# ---------------------------------------------------------------------------------------------- result

@dataclasses.dataclass(frozen=True)
class SweepResult:
    """A sweep's members: ``coords`` name -> (B,) values; ``final`` the batched final
    ``State`` (leading axis B; no contact cache); ``observed`` name -> arrays with
    leading axis B (``OBSERVABLES``); ``t`` (K+1,) the output times, s; ``info``
    run statistics (``wall_time_s``, ``regrowths``, ``max_overlap`` (B,), ...)."""

    coords: dict
    final: State
    observed: dict
    t: np.ndarray
    info: dict

    @property
    def size(self) -> int:
        return int(np.asarray(self.final.x).shape[0])

    def mask(self, **coords) -> np.ndarray:
        """(B,) bool: the members whose coordinates equal the given values."""
        m = np.ones(self.size, bool)
        for name, val in coords.items():
            if name not in self.coords:
                raise ValueError(f"no coordinate {name!r}; the sweep's are {sorted(self.coords)}")
            have = np.asarray(self.coords[name])
            hit = np.isclose(have, float(val), rtol=1e-9, atol=0) if have.dtype.kind == "f" else have == val
            if not hit.any():
                raise ValueError(f"{name} = {val!r} is not in the sweep; its values are {sorted(set(have.tolist()))}")
            m &= hit
        return m

    def sel(self, **coords) -> "SweepResult":
        """The members whose coordinates equal the given values (``res.sel(mu=0.5, seed=2)``),
        as a SweepResult (leading axis kept); ValueError for an unknown name or value."""
        idx = np.flatnonzero(self.mask(**coords))
        if idx.size == 0:
            raise ValueError(f"no member has {coords}")
        take = lambda a: np.asarray(a)[idx]
        final = State(x=take(self.final.x), v=take(self.final.v), omega=take(self.final.omega),
                      t=take(np.broadcast_to(np.asarray(self.final.t), (self.size,))))
        info = {k: (take(v) if np.shape(v)[:1] == (self.size,) else v) for k, v in self.info.items()}
        return SweepResult({k: take(v) for k, v in self.coords.items()}, final,
                           {k: take(v) for k, v in self.observed.items()}, self.t, info)

    def to_npz(self, path) -> str:
        """Write the result to ``path`` (.npz) atomically, no pickle (``jaxgran.io.save_run``)."""
        from .io import save_run
        records = {"coords": dict(self.coords), "observed": dict(self.observed), "t": np.asarray(self.t),
                   "info": dict(self.info)}
        return save_run(path, self.final, records, {"kind": "jaxgran.SweepResult", "coords": list(self.coords)})

    @classmethod
    def from_npz(cls, path) -> "SweepResult":
        """Read a file written by ``to_npz`` (``np.load(allow_pickle=False)`` underneath)."""
        from .io import load_run
        state, records, meta = load_run(path)
        if meta.get("kind") != "jaxgran.SweepResult":
            raise ValueError(f"{path}: not a jaxgran SweepResult file (meta kind {meta.get('kind')!r})")
        coords = {k: records["coords"][k] for k in meta["coords"]}
        final = State(x=np.asarray(state.x), v=np.asarray(state.v), omega=np.asarray(state.omega),
                      t=np.asarray(state.t))
        return cls(coords, final, dict(records.get("observed", {})), np.asarray(records["t"]),
                   dict(records.get("info", {})))


# ---------------------------------------------------------------------------------------------- CD sweep

@functools.partial(jax.jit, static_argnames=("solver", "n_steps", "every", "record", "observe", "batching",
                                             "mesh"))
def _sweep_chunk(scene, params, state, solver, n_steps, every, record, observe, batching, mesh=None):
    """One chunk of the whole batch: ``rollout`` over the (params, state) members,
    vmapped (``batching="vmap"``) or one member after another (``"map"``); over a
    ``mesh``, each device runs its own members (``jax.shard_map``: the CPU kernel is
    an FFI call, which the partitioner would not split)."""
    run = functools.partial(_members, solver=solver, n_steps=n_steps, every=every, record=record,
                            observe=observe, batching=batching)
    if mesh is not None:
        batch, whole = jax.sharding.PartitionSpec("batch"), jax.sharding.PartitionSpec()
        # no collective: every device runs its members alone, so no replication check
        run = jax.shard_map(run, mesh=mesh, in_specs=(whole, batch, batch), out_specs=batch, check_vma=False)
    return run(scene, params, state)


def _members(scene, params, state, *, solver, n_steps, every, record, observe, batching):
    """``_sweep_chunk`` on one device."""
    mass = scene.mass

    def member(p, s):
        final, rec, info = rollout(scene, p, s, solver, n_steps, record=record, every=every, checkpoint=False)
        out = {}
        if "states" in observe or "first_crack" in observe:
            out.update(x=rec["x"], v=rec["v"], omega=rec["omega"])
        if "com" in observe:
            out["com"] = jnp.einsum("kni,n->ki", rec["x"], mass / jnp.sum(mass))
        for key in ("wall_impulse", "impacts", "impulse"):
            if key in observe:
                out[key] = rec[key]
        return final, out, info

    if batching == "map":
        return jax.lax.map(lambda ps: member(*ps), (params, state))
    return jax.vmap(member)(params, state)


def auto_batching(devices, solver: Solver, members: int, cores: int | None = None) -> str:
    """What ``batching="auto"`` runs for ``members`` on ``devices``: "vmap" on
    accelerators, and on CPU devices when the members' sweeps can share out the
    ``cores`` (None: the machine's) that the devices leave over -- fewer devices than
    cores, two members or more per device, the compiled loop (``Solver.kernel``
    "numba") and numba threads that may be called from XLA (``_native.member_threads``);
    "map" otherwise.  On the paper's pile, B = 16, one device on two cores: vmap 2.07x
    the loop's throughput, map 0.80x; two devices: map 2.51x, vmap 2.10x (docs/sweeps.md)."""
    if devices[0].platform != "cpu":
        return "vmap"
    cores = (os.cpu_count() or 1) if cores is None else cores
    spare = len(devices) < cores and members >= 2 * len(devices)
    return "vmap" if spare and _native.kernel_for(solver) == "numba" and _native.member_threads() else "map"


def _mesh_sharding(b, devices=None):
    """(NamedSharding of the batch axis over ``devices`` (None: all), padded B), or
    (None, b) on one device."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices is empty")
    n_dev = len(devices)
    if n_dev == 1:
        return None, b
    mesh = jax.make_mesh((n_dev,), ("batch",), axis_types=(jax.sharding.AxisType.Auto,), devices=devices)
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch")), -(-b // n_dev) * n_dev


def _put(tree, sharding):
    if sharding is None:
        return tree
    return jax.device_put(tree, sharding)


def _chunk_intervals(n_int, target):
    """Intervals per chunk: a divisor of n_int near ``target`` so every chunk has one length
    (one compilation); ``target`` itself when n_int has no divisor above target / 4."""
    target = max(1, min(target, n_int))
    for k in range(target, 0, -1):
        if n_int % k == 0:
            return k if k * 4 >= target else target
    return target


def sweep(scene: Scene, params, state: State, solver: Solver, t_end: float, *, seeds=None,
          observe=("states",), every: float | None = None, progress: bool | None = None,
          chunk_steps: int | None = None, max_regrow: int = 6, devices=None,
          batching: str = "auto") -> SweepResult:
    """Run every member of a parameter (and seed) grid by contact dynamics, as one
    compiled program: ``jaxgran.rollout`` over the members, shared out over the devices
    (``batching``, below).

    params: a batched ``Params`` (leaves scalars or (P,) arrays) or the
      ``(params, coords)`` of ``jaxgran.grid``.
    state: one ``State`` every member starts from, or with ``seeds`` a stacked
      State, one per seed (``seed_states(seeds, preset)`` builds the paper's
      piles); the batch is then params x seeds (seed fastest), B = P S, and
      ``coords['seed']`` holds each member's seed.
    observe: names from ``OBSERVABLES``; only those are computed and kept.
    every: output interval, s (a multiple of ``solver.dt``; None: the whole run).
    progress: one bar over the chunks of the whole batch (as ``simulate``'s).
    chunk_steps: steps per compiled chunk (None: about 1 s of the batch's wall
      time, rounded so that all chunks have one length and so compile once).

    Buffers (neighbour list, cells, colours) are sized for the worst member.
    After each chunk the overflow bits of every member are checked: an overflow
    in any member enlarges the buffers and redoes that chunk for the whole batch
    (up to ``max_regrow`` times, then ``ContactOverflowError``), so no member is
    ever silently wrong.  Unlike ``simulate``, a sweep does not split steps into
    sub-steps for very fast particles: their neighbour skin grows instead.
    batching: ``"vmap"`` vectorises the members; ``"map"`` runs them one after
      another inside the same compiled program (``jax.lax.map``), each device its
      own share (``jax.shard_map``, also for vmap); ``"auto"``: vmap, whose members'
      sweeps share out the cores on numba's threads, unless the CPU devices leave
      no core spare (one device per core) or the members cannot use the threads:
      map then (``auto_batching``; docs/sweeps.md).
    The batch axis is sharded over ``devices`` (None: every device,
    ``jax.devices()``) by ``jax.sharding.NamedSharding`` on a one-axis mesh
    ("batch", ``AxisType.Auto``), B padded to a multiple of the device count
    (with copies of member 0, dropped from the result); one device runs it
    unsharded.  JAX shows one device per CPU, not per core: the default
    (``"auto"``, vmapped there) reaches every core through numba's threads (on the
    paper's pile, B = 16 on 2 cores: 2.07x the loop's throughput), and one device
    per core, ``jax.config.update("jax_num_cpu_devices", os.cpu_count())`` before
    JAX's first computation, mapped on each, a little more (2.51x).  Across machines, start every process with
    ``jax.distributed.initialize()`` first: ``jax.devices()`` then lists them
    all.  Changing the values of the grid (same B, same friction on/off, same
    buffers) compiles nothing new.
    Warns ``jaxgran.AccuracyWarning`` once, as ``simulate`` does, from the
    worst member's overlap (``info['max_overlap']`` holds each member's;
    ``info['regrowths']`` counts the batch's regrowths, which do not warn).
    Members equal their single runs (``jaxgran.simulate``) up to float32
    round-off: their buffers are padded differently, so sums run in another
    order (a few um after hundreds of steps of a dense pile).
    """
    observe = normalise_observe(observe)
    record = record_for(observe)
    leaves, coords, (xs, vs, ws, ts), b = batch_members(params, state, seeds)
    if not isinstance(solver, Solver):
        raise TypeError(f"solver must be a jaxgran.Solver, got {type(solver).__name__}")
    dtype = jnp.asarray(xs).dtype
    pb = Params(**{f: jnp.asarray(v, dtype) for f, v in leaves.items()})
    sb = State(x=jnp.asarray(xs, dtype), v=jnp.asarray(vs, dtype), omega=jnp.asarray(ws, dtype),
               t=jnp.asarray(ts, dtype))
    scene, pb, sb = prepare(scene, pb, sb, solver, batched=True)
    if not np.allclose(ts, ts[0], rtol=0, atol=1e-12):
        raise ValueError(f"every member must start at one time, got state.t = {sorted(set(ts.tolist()))}")
    check_t_end(State(x=sb.x[0], v=sb.v[0], omega=sb.omega[0], t=float(ts[0])), t_end)
    grid_ = _run.time_grid(float(ts[0]), t_end, every, dt=solver.dt)
    k_every, n_int = grid_.per_interval, grid_.n_intervals
    solver = solver.replace(friction=friction_on(solver, pb))
    if isinstance(max_regrow, bool) or not isinstance(max_regrow, int) or max_regrow < 0:
        raise ValueError(f"max_regrow must be an int >= 0, got {max_regrow!r}")

    sharding, b_pad = _mesh_sharding(b, devices)
    if batching == "auto":
        batching = auto_batching(list(devices or jax.devices()), solver, b_pad)
    if batching not in ("vmap", "map"):
        raise ValueError(f'batching must be "auto", "vmap" or "map", got {batching!r}')
    mesh = None if sharding is None else sharding.mesh
    if batching == "vmap":
        solver = dense_if_transformed(solver)
    pad = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], b_pad - b, axis=0)]) if b_pad > b else a
    pb = jax.tree_util.tree_map(pad, pb)
    sb = State(x=pad(sb.x), v=pad(sb.v), omega=pad(sb.omega), t=pad(jnp.asarray(sb.t)))
    sb = init_contacts(scene, sb, solver)

    n = int(np.shape(scene.radius)[0])
    if chunk_steps is None:
        target = max(1, min(2000, 512000 // max(n * b_pad, 1)) // k_every)
    elif isinstance(chunk_steps, bool) or not isinstance(chunk_steps, int) or chunk_steps < 1:
        raise ValueError(f"chunk_steps must be an int >= 1 or None, got {chunk_steps!r}")
    else:
        target = max(1, chunk_steps // k_every)
    per_chunk = _chunk_intervals(n_int, target) if n_int else 1
    n_chunks = -(-n_int // per_chunk) if n_int else 0

    pb = _put(pb, sharding)
    bar = _progress.bar(n_chunks, progress, desc="jaxgran.sweep", unit="chunk")
    wall0 = time.perf_counter()
    parts, done, regrow = [], 0, 0
    worst_overlap = np.zeros(b_pad)
    start = sb
    while done < n_int:
        k = min(per_chunk, n_int - done)
        st_in = _put(start, sharding)
        final, out, info = _sweep_chunk(scene, pb, st_in, solver, k * k_every, k_every, record, observe, batching,
                                        mesh)
        bits = np.asarray(info["overflow"])
        if bits.any():
            regrow += 1
            all_bits = int(np.bitwise_or.reduce(bits))
            if regrow > max_regrow:
                raise ContactOverflowError(
                    f"contact buffers overflowed ({describe_overflow(all_bits)}) in members "
                    f"{np.flatnonzero(bits[:b]).tolist()} {regrow} times; set Solver.max_neighbors/"
                    "max_per_cell/max_colors larger, or reduce dt")
            start = jax.device_get(start)
            start = start.replace(contacts=allocate_members(scene, start, solver, all_bits))
            continue
        worst_overlap = np.maximum(worst_overlap, np.asarray(info["max_overlap"]))
        parts.append({key: np.asarray(v) for key, v in out.items()})
        start = final
        done += k
        bar.update(1)
    bar.close()

    observed = _join(parts, observe, (xs, vs, ws), b, scene, grid_)
    final = jax.device_get(start)
    t_final = np.full(b, grid_.time_at(grid_.n_ticks), np.float64)
    final = State(x=np.asarray(final.x)[:b], v=np.asarray(final.v)[:b], omega=np.asarray(final.omega)[:b], t=t_final)
    info = {"wall_time_s": time.perf_counter() - wall0, "regrowths": regrow, "max_overlap": worst_overlap[:b],
            "devices": 1 if sharding is None else len(sharding.mesh.devices.flat), "chunks": n_chunks, "engine": "cd",
            "batching": batching}
    # one warning for the batch, from its worst member, as simulate gives for a run
    warn_if_inaccurate({"max_overlap": float(worst_overlap[:b].max(initial=0.0))}, scene.radius, solver.dt)
    return SweepResult(coords, final, observed, grid_.edges(), info)


def _join(parts, observe, initial, b, scene, grid_):
    """The observables of the whole run from its chunks (t0 rows prepended)."""
    x0, v0, w0 = initial
    cat = lambda key: np.concatenate([p[key] for p in parts], axis=1)[:b]
    observed = {}
    if "states" in observe or "first_crack" in observe:
        x = np.concatenate([np.asarray(x0)[:, None], cat("x")], axis=1) if parts else np.asarray(x0)[:, None]
    if "states" in observe:
        observed["x"] = x
        observed["v"] = np.concatenate([np.asarray(v0)[:, None], cat("v")], axis=1) if parts else v0[:, None]
        observed["omega"] = np.concatenate([np.asarray(w0)[:, None], cat("omega")], axis=1) if parts else w0[:, None]
    if "com" in observe:
        m = np.asarray(scene.mass, float)
        c0 = np.einsum("bni,n->bi", np.asarray(x0, float), m / m.sum())[:, None]
        observed["com"] = np.concatenate([c0, cat("com")], axis=1) if parts else c0
    for key in ("wall_impulse", "impacts", "impulse"):
        if key in observe:
            observed[key] = cat(key) if parts else np.zeros((b, 0))
    if "first_crack" in observe:
        t = grid_.edges()
        observed["first_crack"] = np.array([observe_records({"x": x[i], "t": t}, scene, ("first_crack",))
                                            ["first_crack"] for i in range(b)])
    return observed

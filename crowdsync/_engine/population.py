"""A living population: a crowd of fixed capacity whose characters enter and leave.

A crowd's state carries ``alive`` (``bool[N]``, ``N`` the capacity). A command batch may
carry ``spawn`` and ``despawn`` (``bool[N]``): at the frame's start a despawned character
is cleared (its state returns to the idle one, its pending starts are dropped and
reported in that frame's ``dropped``) and dies; a spawned one starts fresh (a reset: a
live character spawned again is a new agent in its column). Commands to dead characters
are ignored; a dead character's state does not change and its frame reports nothing
(``clip`` -1, every other field 0).

Stages of one frame (:func:`frame`):

1. **Population.** ``live = (alive | spawn) & ~(despawn & ~spawn)``; a spawn is a reset
   command.
2. **Compaction.** The live columns' indices, in order (``jnp.nonzero(live, size=...)``).
3. **Quiet path, in chunks.** The cheap no-command, no-boundary step runs over chunks of
   ``chunk`` live characters (gathered, stepped, scattered back) in a ``lax.while_loop``
   whose trip count is the number of chunks holding live characters: the frame's cost
   grows with the live characters, not the capacity, whatever their columns (a
   fragmented population costs what a contiguous one does). When every column is alive
   the quiet step runs over the whole crowd in place (no gather).
4. **Busy buffers.** The live characters that cross a step boundary with no command and
   no start pending run the boundary step (the full frame step without the commands
   stage and the joins, bit for bit what it gives them), compacted once and in rounds of
   ``b = min(buffer, max(64, N / 32))``; then the ones with commands or a pending start,
   and the ones despawned this frame, run the full frame step in rounds of
   ``max(64, b / 4)`` (they are fewer and each costs more). The trip counts follow the
   busy ones (smaller rounds than without a population, whose one round of ``N / 8``
   would cost a crowd a quarter alive twice what its busy characters need); the
   despawned ones leave cleared with a dead frame.

The alive count is traced: a population change compiles nothing new.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import state as S
from . import step as E


def agent_mask(name: str, agents, n: int) -> np.ndarray:
    """``bool[n]`` from agent ids (an integer or a 1-D integer array) or a ``bool[n]`` mask.

    Raises:
      TypeError: neither integers nor bools.
      ValueError: a mask of another shape, ids not 1-D, an id out of ``[0, n)``.
    """
    a = np.asarray(agents)
    if a.dtype == np.bool_:
        if a.shape != (n,):
            raise ValueError(f"{name}: a mask of shape {a.shape} must be ({n},) (or give agent ids)")
        return a.copy()
    if not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"{name}: expected agent ids (integers) or a bool[{n}] mask, got dtype {a.dtype}")
    if a.ndim > 1:
        raise ValueError(f"{name}: agent ids of shape {a.shape} must be a scalar or 1-D")
    a = a.reshape(-1)
    bad = (a < 0) | (a >= n)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}[{i}]: agent id {int(a[i])} is out of range [0, {n}) (the crowd's capacity)")
    mask = np.zeros(n, bool)
    mask[a] = True
    return mask


def alive_mask(alive, n: int) -> np.ndarray:
    """``init(alive=...)``: True / False (everyone / no one), agent ids or a ``bool[n]`` mask."""
    if isinstance(alive, (bool, np.bool_)):
        return np.full(n, bool(alive))
    return agent_mask("alive", alive, n)


def _dead_frame(one_frame):
    """The frame of a dead character: ``clip`` -1, every other field 0 (nothing plays)."""
    z = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), one_frame)
    return z._replace(clip=jnp.full(one_frame.clip.shape, -1, one_frame.clip.dtype))


def _where(mask, new, old):
    """Per character (``mask`` ``bool[N]``): ``new`` where set, else ``old`` (pytrees)."""
    def pick(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
        return jnp.where(m, x, y)
    return jax.tree_util.tree_map(pick, new, old)


def _fresh(s: S.CharState, prm: S.Params):
    a, k = s.elem.shape[1:]
    return S.init_state(a, k - 1, prm, s.u.dtype, record=s.w_start is not None)


# The rounds of the characters with commands are this many times smaller than those of
# the ones that only cross a boundary: they are fewer (about 1 % of a crowd against 5 %
# in natural traffic) and each costs more.
HEAVY_ROUND = 4


def _rows(p: S.CrowdState, gi) -> S.CharState:
    """Characters ``gi`` of stored blocks (clipped to the last), unpacked; no ``alive``."""
    blocks = {b: jnp.take(getattr(p, b), gi, axis=0, mode="clip") for b in S.BLOCKS}
    st = S.unpack_state(S.CrowdState(alive=jnp.zeros(gi.shape, bool), **blocks))
    return jax.lax.optimization_barrier(dataclasses.replace(st, alive=None))


def _packed(st: S.CharState, alive) -> S.CrowdState:
    """``st`` packed into blocks behind an optimization barrier, with ``alive``."""
    q = S.pack_state(jax.lax.optimization_barrier(dataclasses.replace(st, alive=None)))
    return dataclasses.replace(q, alive=alive)


def _set_rows(p: S.CrowdState, ids, st: S.CharState) -> S.CrowdState:
    """Stored blocks with characters ``ids`` (out of range: dropped) set to ``st``."""
    q = _packed(st, None)
    return dataclasses.replace(p, **{b: getattr(p, b).at[ids].set(getattr(q, b), mode="drop") for b in S.BLOCKS})


class _ByDtype:
    """A pytree of per-character arrays as one ``[M, W]`` array per dtype (and back).

    The rounds scatter their frames into these: a few scatters per round instead of one
    per field.
    """

    def __init__(self, one):
        leaves, self.treedef = jax.tree_util.tree_flatten(one)
        self.spec, used = [], {}
        for x in leaves:
            key, width = jnp.dtype(x.dtype).name, int(np.prod(x.shape, dtype=int))
            self.spec.append((key, used.get(key, 0), width, tuple(x.shape)))
            used[key] = used.get(key, 0) + width
        self.keys = tuple(used)

    def pack(self, tree):
        cols = {k: [] for k in self.keys}
        for x, (key, _, width, _) in zip(jax.tree_util.tree_leaves(tree), self.spec):
            cols[key].append(x.reshape(x.shape[:1] + (width,)))
        return {k: c[0] if len(c) == 1 else jnp.concatenate(c, axis=-1) for k, c in cols.items()}

    def unpack(self, packed):
        leaves = [packed[key][:, off:off + width].reshape(packed[key].shape[:1] + shape)
                  for key, off, width, shape in self.spec]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


def frame(lib, prm, clip_tau0, state: S.CharState | S.CrowdState, cmds: S.Commands, dt, rate, record: bool,
          buffer: int | None, chunk: int):
    """One frame of a crowd with a living population (module docstring); ``(state, Frame)``.

    A :class:`~crowdsync._engine.state.CrowdState` (stored blocks) comes back as one: the
    rounds gather their characters' rows from its blocks and scatter their results into
    blocks (a few gathers and scatters per round instead of one per field; the step
    functions see the fields, unpacked behind optimization barriers).
    """
    packed = state if isinstance(state, S.CrowdState) else None
    if packed is not None:
        state = jax.lax.optimization_barrier(S.unpack_state(packed))
    n = rate.shape[0]
    alive = state.alive
    s = dataclasses.replace(state, alive=None)
    none = jnp.zeros((n,), bool)
    spawn = none if cmds.spawn is None else cmds.spawn
    gone = none if cmds.despawn is None else cmds.despawn & ~spawn
    c = dataclasses.replace(cmds, spawn=None, despawn=None, reset=cmds.reset | spawn)
    # 1. Population.
    live = (alive | spawn) & ~gone
    full = jax.vmap(functools.partial(E.frame_step, record=record),
                    in_axes=(0, 0, None, None, None, None, 0))
    quiet = jax.vmap(E.quiet_step, in_axes=(0, None, None, None, None, 0))
    crossing = jax.vmap(E.boundary_step, in_axes=(0, None, None, None, None, 0))
    fresh = _fresh(s, prm)
    one = jax.eval_shape(lambda s1, c1: E.frame_step(s1, c1, lib, prm, clip_tau0, dt, rate[0], record),
                         jax.tree_util.tree_map(lambda x: x[0], s), jax.tree_util.tree_map(lambda x: x[0], c))[1]
    dead = _dead_frame(one)

    def leave(st, fr, old, going):
        """Despawned characters: cleared state, a dead frame that reports the dropped starts."""
        k = going.shape[0]
        st = _where(going, jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), fresh), st)
        d = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), dead)
        d = d._replace(dropped=old.status == S.PENDING)
        return st, _where(going, d, fr)

    if record or buffer is None:
        s2, f2 = full(s, c, lib, prm, clip_tau0, dt, rate)
        s2, f2 = leave(s2, f2, s, gone)
        s2 = _where(live | gone, s2, s)
        f2 = _where(live | gone, f2, jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), dead))
        if packed is not None:
            return _packed(s2, live), f2
        return dataclasses.replace(s2, alive=live), f2

    # 2. Compaction.
    m = -(-n // chunk)
    count = jnp.sum(live.astype(jnp.int32))
    idx = jnp.nonzero(live, size=m * chunk, fill_value=n)[0]
    gather = lambda tree, gi: jax.tree_util.tree_map(lambda x: jnp.take(x, gi, axis=0, mode="clip"), tree)  # noqa: E731
    scatter = lambda out, ids, v: jax.tree_util.tree_map(lambda o, x: o.at[ids].set(x, mode="drop"), out, v)  # noqa: E731
    by_dtype = _ByDtype(dead)
    out_frame = by_dtype.pack(jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), dead))

    if packed is not None:  # the state's rows from its blocks, and into blocks
        rows_of = functools.partial(_rows, packed)
        set_rows = _set_rows
    else:
        rows_of = functools.partial(gather, s)
        set_rows = scatter

    # 3. Quiet path: everyone in place, or the live chunks.
    def everyone(carry):
        st, fr = quiet(s, lib, prm, clip_tau0, dt, rate)
        return (st if packed is None else _packed(st, packed.alive)), by_dtype.pack(fr)

    def in_rounds(ids, size, total, step, carry):
        """``step`` over ``ids`` in rounds of ``size`` (the first ``total`` are real), its
        ``(state, frame)`` scattered into ``carry``; the trip count follows ``total``."""
        def cond(cr):
            return cr[0] * size < total

        def body(cr):
            k, st, fr = cr
            sel = jax.lax.dynamic_slice_in_dim(ids, k * size, size)
            s2, f2 = step(jnp.minimum(sel, n - 1))
            return k + 1, set_rows(st, sel, s2), scatter(fr, sel, by_dtype.pack(f2))

        _, st, fr = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32),) + carry)
        return st, fr

    def chunks(carry):
        return in_rounds(idx, chunk, count, lambda gi: quiet(rows_of(gi), lib, prm, clip_tau0, dt,
                                                              jnp.take(rate, gi, mode="clip")), carry)

    out_state, out_frame = jax.lax.cond(count == n, everyone, chunks, (s if packed is None else packed, out_frame))

    # 4. Busy buffers: the characters that only cross a step boundary, then the ones with
    # commands or a pending start (and the despawned), each compacted once, then in rounds.
    need = (jax.vmap(E.needs_full_step, in_axes=(0, 0, None, 0))(s, c, dt, rate) & live) | gone
    heavy = need & (jax.vmap(E.needs_commands)(s, c) | gone)
    b = min(buffer, max(64, n // 32))

    def compacted(mask, size, step, carry):
        ids = jnp.nonzero(mask, size=-(-n // size) * size, fill_value=n)[0]
        return in_rounds(ids, size, jnp.sum(mask.astype(jnp.int32)), step, carry)

    def boundary_step(gi):
        return crossing(rows_of(gi), lib, prm, clip_tau0, dt, jnp.take(rate, gi, mode="clip"))

    def busy_step(gi):
        old = rows_of(gi)
        s2, f2 = full(old, gather(c, gi), lib, prm, clip_tau0, dt, jnp.take(rate, gi, mode="clip"))
        return leave(s2, f2, old, jnp.take(gone, gi, mode="clip"))

    carry = compacted(need & ~heavy, b, boundary_step, (out_state, out_frame))
    out_state, out_frame = compacted(heavy, max(64, b // HEAVY_ROUND), busy_step, carry)
    return dataclasses.replace(out_state, alive=live), by_dtype.unpack(out_frame)


@functools.partial(jax.jit, donate_argnums=(0,))
def repopulate(state, prm: S.Params, spawn, despawn):
    """Outside a frame: spawned characters start fresh and live, despawned ones are cleared and die."""
    if isinstance(state, S.CrowdState):
        return S.pack_state(_repopulate(S.unpack_state(state), prm, spawn, despawn))
    return _repopulate(state, prm, spawn, despawn)


def _repopulate(state: S.CharState, prm: S.Params, spawn, despawn):
    s = dataclasses.replace(state, alive=None)
    n = spawn.shape[0]
    fresh = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), _fresh(s, prm))
    change = spawn | despawn
    s = _where(change, fresh, s)
    return dataclasses.replace(s, alive=(state.alive | spawn) & ~(despawn & ~spawn))


class ColumnPool:
    """Crowd columns for agents that come and go (host side, between frames).

    An entering agent takes a free column; a leaving one frees its column. A column freed
    in a frame goes to an agent entering in the same frame only when no other column is
    free (then that frame's spawn is also a reset of the column). Drives
    :meth:`crowdsync.Crowd.commands` / :meth:`crowdsync.LocomotionController.update`'s
    ``spawn=`` and ``despawn=``.

    Args:
      capacity: the crowd's columns.
      agents: how many agents (ids ``0 .. agents - 1``) may ever be seen.
    """

    def __init__(self, capacity: int, agents: int):
        self.capacity = int(capacity)
        self.column = np.full(int(agents), -1, np.int64)   # int64[M] each agent's column, -1 absent
        self._free = list(range(self.capacity - 1, -1, -1))

    def update(self, alive, where: str = "alive") -> tuple[np.ndarray, np.ndarray]:
        """Moves to the agents alive now (``bool[M]``).

        Returns:
          ``(spawn, despawn)``: ``int64`` column ids to spawn (entering agents) and to
          despawn (columns left and not taken again this frame).

        Raises:
          ValueError: more agents alive than columns.
        """
        alive = np.asarray(alive, bool)
        if alive.shape != self.column.shape:
            raise ValueError(f"{where}: shape {alive.shape} must be {self.column.shape} (one per agent)")
        leaving = np.flatnonzero((self.column >= 0) & ~alive)
        left_now = [int(c) for c in self.column[leaving]]
        self.column[leaving] = -1
        entering = np.flatnonzero(alive & (self.column < 0))
        if len(entering) > len(self._free) + len(left_now):
            raise ValueError(f"{where}: {int(alive.sum())} agents are alive, more than the capacity "
                             f"of {self.capacity} columns")
        new = np.array([self._free.pop() if self._free else left_now.pop() for _ in entering], np.int64)
        self._free.extend(left_now)
        self.column[entering] = new
        return new, np.setdiff1d(np.array(left_now, np.int64), new)

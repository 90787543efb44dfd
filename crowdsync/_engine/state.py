"""The engine's types: parameters, one character's state, its commands and its outputs.

Every leaf has a fixed shape (``A`` action slots, ``K = window + 1`` window rows); in a
crowd every per-character leaf gets a leading ``N`` axis. Each field's comment gives its
dtype and shape for one character. Fields only a recording state carries (for
timelines) are grouped at the end and are None otherwise.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .clips import ELEMENT_DTYPE
from .codes import SlotStatus

FREE, PENDING, ACTIVE, STOPPING, LEAVING = (int(x) for x in SlotStatus)
MAX_CROSSINGS = 8  # step boundaries crossed in one frame at most
ELEM = ELEMENT_DTYPE  # bounded element indices (<= the library's max_length, checked there)
AGE_MAX = 2**30


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Traced engine parameters (a sweep of these compiles nothing new).

    Attributes:
      idle_step: ``float[]`` duration of a step nobody votes on (s).
      min_step: ``float[]`` shortest step duration (s).
      max_start_delay: ``int32[]`` retries of a pending start; ``-1`` waits forever.
      tension: ``float[]`` cardinal spline tension in ``[0, 1)``.
      join_vote: ``bool[]`` an action that joins at a step's start (a boundary, or
        ``u = 0``) votes on that step, re-frozen with its vote (so a one-shot plays its
        own element durations); False (the paper's): the step keeps the duration frozen
        before the join (unless it had no vote or all its voters are leaving), and the
        joiner's vote first counts in the next one.
      join_rate: ``float[]`` the fastest an action that joins at a step's start plays that
        step when its frozen duration stays (no re-freeze): an entry element longer than
        ``join_rate`` times the step is held over as many steps as that needs (at most the
        window); ``inf``: never held (the paper's squeeze).
    """

    idle_step: jax.Array
    min_step: jax.Array
    max_start_delay: jax.Array
    tension: jax.Array
    join_vote: jax.Array
    join_rate: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CharState:
    """One character (a leading ``N`` axis on every leaf in a crowd).

    Row 0 of the window is the current step c, row 1 the next (both frozen: their
    durations are fixed), rows 2.. the planned steps after them. Time is kept relative to
    the current step (``u``), and the motion time of a cyclic clip modulo its cycle, so
    precision does not degrade over long runs.
    """

    # --- per slot: the action and its request ------------------------------------------
    status: jax.Array  # int8[A] SlotStatus: FREE, PENDING, ACTIVE, STOPPING, LEAVING
    clip: jax.Array  # int32[A] clip id
    priority: jax.Array  # float[A] blend and planning priority
    fade_in: jax.Array  # float[A] seconds
    fade_out: jax.Array  # float[A] seconds (also the end cap of a non-cyclic clip)
    entry: jax.Array  # int8[A] the entry rule's code (codes.Entry)
    ramp: jax.Array  # float[A] activation ramp now
    slope: jax.Array  # float[A] the ramp's slope per real second
    tried: jax.Array  # bool[A] a pending request was tried once
    retries: jax.Array  # int32[A] failed tries of a pending request after the first
    age: jax.Array  # int32[A] frames since the request took effect (queue order)
    # --- per slot and window row: the plan -----------------------------------------------
    elem: jax.Array  # ELEMENT_DTYPE[A, K] bounded element index
    present: jax.Array  # bool[A, K] the slot takes part in the row
    adv: jax.Array  # bool[A, K] it advanced to a new element there (else holds)
    released: jax.Array  # bool[A, K] released by plan rule 3 (counts as DS)
    # --- frozen rows 0 and 1 ---------------------------------------------------------------
    dur: jax.Array  # float[2] D_c, D_{c+1}: step durations (character time)
    voted: jax.Array  # bool[2] someone voted on the duration
    clamped: jax.Array  # bool[2] the duration was raised to min_step
    share: jax.Array  # float[A, 2] each slot's motion time in the row
    # --- per slot: the warp segment of the current step --------------------------------------
    t_prev: jax.Array  # float[A] the previous knot, step-relative (<= 0)
    share_prev: jax.Array  # float[A] motion time from the previous knot to the step start
    has_prev: jax.Array  # bool[A] the previous knot exists
    rem: jax.Array  # float[A] motion time of a held element still to share out
    tau0: jax.Array  # float[A] knot sequence time at the start of the slot's segment
    seg0: jax.Array  # float[A] step-relative start of that segment (a mid-step join)
    # --- per character: clocks -------------------------------------------------------------
    u: jax.Array  # float[] character time since the start of step c
    u_err: jax.Array  # float[] u's compensated rounding error (TwoSum)
    neutral_tau: jax.Array  # float[] the neutral clip's sequence time (0 without one)
    support_prev: jax.Array  # int8[] the last frame's support (footstep events)
    # --- recording only (None unless recording) ---------------------------------------------
    planned: jax.Array | None = None  # bool[A, K] slots that took part in planning each row
    vote: jax.Array | None = None  # float[A, 2] the frozen votes
    w_start: jax.Array | None = None  # float[A] blend weights at the step start
    a_start: jax.Array | None = None  # float[A] activations at the step start
    fresh: jax.Array | None = None  # bool[A] the slot joined during this step
    join_offset: jax.Array | None = None  # float[A] real time into the frame of the last join
    join_failed: jax.Array | None = None  # int32[A] failed tries before it
    plan_cand: jax.Array | None = None  # int8[A, K] candidate phases per planned row (DS: none)
    plan_rule: jax.Array | None = None  # int8[K] plan rule used (0: not planned)
    plan_x: jax.Array | None = None  # int8[K] rule 2's constraint phase
    # --- crowd only (None for one character: the per-character step never sees it) -------
    alive: jax.Array | None = None  # bool[] in a crowd's state (its living population, population.py)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Commands:
    """One frame's commands for one character (leading ``N`` in a crowd).

    The entry rule's codes are :class:`~crowdsync._engine.codes.Entry`'s: 0 ``"first"``, 1 ``"best"``,
    2 ``"same"``.
    """

    reset: jax.Array  # bool[]
    stop: jax.Array  # bool[A]
    stop_fade: jax.Array  # float[A] the stop's fade-out, < 0 for the action's own
    start: jax.Array  # bool[A]
    clip: jax.Array  # int32[A] the started clip
    priority: jax.Array  # float[A]
    fade_in: jax.Array  # float[A]
    fade_out: jax.Array  # float[A]
    entry: jax.Array  # int8[A] the entry rule
    # read by the crowd only (its living population): a character enters (starts fresh)
    # or leaves (cleared, dead)
    spawn: jax.Array | None = None  # bool[] or None
    despawn: jax.Array | None = None  # bool[] or None


class StepRecord(NamedTuple):
    """The step that just ended (only produced when recording, for timelines).

    ``valid`` bool[]; ``offset`` float[] real time from the frame's start to the
    boundary; ``duration`` float[] (actual, character time); ``cut``/``reset`` (the step
    was cut short by an idle join / ended by a reset), ``clamped``/``voted`` bool[]; ``support`` int8[]; per slot ``present``, ``adv``, ``released``, ``planned``
    bool[A], ``clip``/``elem`` int32[A], ``phase`` int8[A], ``tau0``, ``seg0``, ``share``,
    ``vote``, ``weight``, ``activation`` float[A]; ``fresh`` bool[A] (joined in this step);
    ``priority`` float[A]; ``rule``/``constraint`` int8[] and ``candidate`` int8[A]: how the
    step was planned (rule 0: never planned, e.g. the first step).
    """

    valid: jax.Array  # bool[] the row holds a step
    offset: jax.Array  # float[] real time from the frame's start to the boundary
    duration: jax.Array  # float[] actual duration (character time)
    cut: jax.Array  # bool[] cut short by an idle join
    reset: jax.Array  # bool[] ended by a reset
    clamped: jax.Array  # bool[]
    voted: jax.Array  # bool[]
    support: jax.Array  # int8[] the step's support
    present: jax.Array  # bool[A]
    adv: jax.Array  # bool[A]
    released: jax.Array  # bool[A]
    planned: jax.Array  # bool[A]
    clip: jax.Array  # int32[A]
    elem: jax.Array  # int32[A]
    phase: jax.Array  # int8[A]
    tau0: jax.Array  # float[A]
    seg0: jax.Array  # float[A]
    share: jax.Array  # float[A]
    vote: jax.Array  # float[A]
    weight: jax.Array  # float[A] at the step start
    activation: jax.Array  # float[A] at the step start
    fresh: jax.Array  # bool[A] joined in this step
    priority: jax.Array  # float[A]
    rule: jax.Array  # int8[] plan rule (0: never planned)
    constraint: jax.Array  # int8[] rule 2's constraint phase
    candidate: jax.Array  # int8[A] candidate phases


class Frame(NamedTuple):
    """One frame's outputs for one character (leading ``N`` in a crowd).

    Per slot (``[A]``): ``clip`` int32 (-1 where nothing plays), ``motion_time`` float
    (warped, seconds of clip time including the clip's tau0), ``weight`` float,
    ``activation`` float, ``phase`` int8 (DS where nothing plays), ``status`` int8
    (:class:`crowdsync.SlotStatus`),
    ``joined`` bool (joined this frame), ``dropped`` bool (a start dropped this frame).
    Per character: ``neutral`` float (the neutral clip's weight), ``neutral_time``
    float (the neutral clip's motion time in seconds of clip time, including its tau0:
    it advances with the character's clock, ``rate * dt`` per frame, from 0 when the
    character is created or reset, wrapped to the neutral's cycle (held at its end if
    it is not cyclic); 0 when the library has no neutral clip), ``support`` int8
    (released slots as DS), ``rate`` float (in use), ``footsteps`` int8 bit set
    (:class:`crowdsync.Footstep`: 1 left landed, 2 left lifted, 4 right landed, 8 right
    lifted), ``pending`` bool,
    ``released``/``clamped``/``overflow``/``cut``/``stop_ignored``/``rate_clamped`` bool
    (:func:`crowdsync.anomaly_flags` packs them, with ``dropped``, into :class:`crowdsync.Anomaly`),
    ``boundaries`` int32 (steps entered this frame). ``records`` holds the steps that
    ended this frame when recording (``MAX_CROSSINGS + 1`` rows), else None.
    """

    clip: jax.Array  # int32[A] (-1 where nothing plays)
    motion_time: jax.Array  # float[A] clip time, tau0 included
    weight: jax.Array  # float[A]
    activation: jax.Array  # float[A]
    phase: jax.Array  # int8[A] (DS where nothing plays)
    status: jax.Array  # int8[A] SlotStatus
    joined: jax.Array  # bool[A] joined this frame
    dropped: jax.Array  # bool[A] a start dropped this frame
    neutral: jax.Array  # float[] the neutral clip's weight
    neutral_time: jax.Array  # float[] the neutral clip's motion time
    support: jax.Array  # int8[]
    rate: jax.Array  # float[] in use
    footsteps: jax.Array  # int8[] Footstep bit set
    pending: jax.Array  # bool[]
    released: jax.Array  # bool[]
    clamped: jax.Array  # bool[]
    overflow: jax.Array  # bool[]
    cut: jax.Array  # bool[]
    stop_ignored: jax.Array  # bool[]
    rate_clamped: jax.Array  # bool[]
    boundaries: jax.Array  # int32[] steps entered this frame
    records: StepRecord | None = None  # StepRecord[MAX_CROSSINGS + 1] when recording
    join_offset: jax.Array | None = None  # float[A] when recording
    join_failed: jax.Array | None = None  # int32[A] when recording


class StepFlags(NamedTuple):
    joined: jax.Array  # bool[A]
    dropped: jax.Array  # bool[A]
    released: jax.Array  # bool[]
    clamped: jax.Array  # bool[]
    stop_ignored: jax.Array  # bool[]
    cut: jax.Array  # bool[]

    @staticmethod
    def zeros(a: int) -> "StepFlags":
        f = jnp.zeros((), bool)
        return StepFlags(jnp.zeros((a,), bool), jnp.zeros((a,), bool), f, f, f, f)

    def merge(self, other: "StepFlags") -> "StepFlags":
        return StepFlags(*(x | y for x, y in zip(self, other)))


# --- construction ------------------------------------------------------------------------

def init_state(slots: int, window: int, params: Params, dtype=jnp.float32,
               record: bool = False) -> CharState:
    """A new idle character: ``T_0 = 0``, ``D_0 = D_1 = idle_step``, nothing playing."""
    a, k = slots, window + 1
    z = lambda *s: jnp.zeros(s, dtype)  # noqa: E731
    b = lambda *s: jnp.zeros(s, bool)  # noqa: E731
    idle = jnp.asarray(params.idle_step, dtype)
    return CharState(
        status=jnp.zeros((a,), jnp.int8), clip=jnp.zeros((a,), jnp.int32),
        priority=z(a), fade_in=z(a), fade_out=z(a), entry=jnp.zeros((a,), jnp.int8), ramp=z(a), slope=z(a),
        tried=b(a), retries=jnp.zeros((a,), jnp.int32), age=jnp.zeros((a,), jnp.int32),
        elem=jnp.zeros((a, k), ELEM), present=b(a, k), adv=b(a, k), released=b(a, k),
        dur=jnp.stack([idle, idle]), voted=b(2), clamped=b(2),
        share=z(a, 2), t_prev=z(a), share_prev=z(a), has_prev=b(a),
        planned=b(a, k) if record else None, vote=z(a, 2) if record else None,
        rem=z(a), tau0=z(a), seg0=z(a), u=z(), u_err=z(), neutral_tau=z(), support_prev=jnp.zeros((), jnp.int8),
        w_start=z(a) if record else None, a_start=z(a) if record else None,
        fresh=b(a) if record else None, join_offset=z(a) if record else None,
        join_failed=jnp.zeros((a,), jnp.int32) if record else None,
        plan_cand=jnp.zeros((a, k), jnp.int8) if record else None,
        plan_rule=jnp.zeros((k,), jnp.int8) if record else None,
        plan_x=jnp.zeros((k,), jnp.int8) if record else None)


def no_commands(slots: int, dtype=jnp.float32) -> Commands:
    a = slots
    return Commands(reset=jnp.zeros((), bool), stop=jnp.zeros((a,), bool),
                    stop_fade=-jnp.ones((a,), dtype), start=jnp.zeros((a,), bool),
                    clip=jnp.zeros((a,), jnp.int32), priority=jnp.zeros((a,), dtype),
                    fade_in=jnp.zeros((a,), dtype), fade_out=jnp.zeros((a,), dtype),
                    entry=jnp.zeros((a,), jnp.int8))


# --- a crowd's stored state: a few blocks, characters first --------------------------------

# Every field of a (non-recording) crowd state, in storage order: (name, block, shape code).
# Shape codes per character: "" scalar, "A" [A], "2" [2], "A2" [A, 2], "AK" [A, K], and
# "AB" the bits of a bool[A, K] (bit r of byte r // 8 of the slot's ceil(K / 8) bytes).
# The quiet step (no command, no boundary: most characters, most frames) reads hot, clip,
# age, elem's row 0 and some codes, and writes ramp, u, u_err, neutral_tau and age
# (benchmarks/claims.py reads the split off its jaxpr); cold, retries, the other rows and
# most codes change only at commands and step boundaries. crowdsync/_engine/fast/engine.h lists
# the same fields in the same order (checked when the compiled frame is loaded).
# Characters first: the compiled frame steps one character at a time, and its fields then
# lie in a cache line or three per block instead of one line per field.
STORAGE = (
    ("priority", "hot", "A"), ("fade_out", "hot", "A"), ("ramp", "hot", "A"), ("slope", "hot", "A"),
    ("share", "hot", "A2"), ("t_prev", "hot", "A"), ("share_prev", "hot", "A"), ("tau0", "hot", "A"),
    ("seg0", "hot", "A"), ("dur", "hot", "2"), ("u", "hot", ""), ("u_err", "hot", ""),
    ("neutral_tau", "hot", ""),
    ("fade_in", "cold", "A"), ("rem", "cold", "A"),
    ("clip", "ints", "A"), ("retries", "ints", "A"), ("age", "ints", "A"),
    ("elem", "rows", "AK"),
    ("status", "codes", "A"), ("entry", "codes", "A"), ("tried", "codes", "A"), ("has_prev", "codes", "A"),
    ("present", "codes", "AB"), ("adv", "codes", "AB"), ("released", "codes", "AB"),
    ("voted", "codes", "2"), ("clamped", "codes", "2"), ("support_prev", "codes", ""),
)
BLOCKS = ("hot", "cold", "ints", "rows", "codes")
_BLOCK_DTYPE = {"ints": jnp.int32, "rows": ELEM, "codes": jnp.uint8}  # hot, cold: the state's float dtype
_FIELD_DTYPE = {"status": jnp.int8, "entry": jnp.int8, "support_prev": jnp.int8, "tried": bool,
                "has_prev": bool, "present": bool, "adv": bool, "released": bool, "voted": bool,
                "clamped": bool, "clip": jnp.int32, "retries": jnp.int32, "age": jnp.int32, "elem": ELEM}


def _row_bytes(k: int) -> int:
    return (k + 7) // 8


def _shape(code: str, a: int, k: int) -> tuple[int, ...]:
    return {"": (), "A": (a,), "2": (2,), "A2": (a, 2), "AK": (a, k), "AB": (a, _row_bytes(k))}[code]


def storage_layout(a: int, k: int) -> dict[str, tuple[str, int, int, tuple[int, ...]]]:
    """``{field: (block, offset, width, shape)}`` for ``A`` slots and ``K`` window rows."""
    out, used = {}, dict.fromkeys(BLOCKS, 0)
    for name, block, code in STORAGE:
        shape = _shape(code, a, k)
        width = int(np.prod(shape, dtype=int))
        out[name] = (block, used[block], width, shape)
        used[block] += width
    return out


def block_widths(a: int, k: int) -> dict[str, int]:
    """Each block's columns per character."""
    lay = storage_layout(a, k)
    return {b: sum(w for blk, _, w, _ in lay.values() if blk == b) for b in BLOCKS}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CrowdState:
    """A crowd's state between frames (from :meth:`crowdsync.Crowd.init`): five blocks with
    the characters first, so a frame passes six buffers instead of thirty, and the window's
    flags are bits. Every :class:`CharState` field reads by name (``state.status``
    unpacks it, ``int8[N, A]``); the step functions take and return this type.

    Widths per character at ``A`` slots and ``K = window + 1`` rows, ``B = ceil(K / 8)``
    bytes of window bits per slot and flag: 342 bytes in all at A = 4, K = 6 in float32
    (the unpacked fields take 402). Of these, the 212 bytes of float32 and 48 of element
    indices are what the engine computes with; the rest are codes and flags.
    """

    hot: jax.Array  # float[N, 10A + 5] read every frame: priority, fade_out, ramp, slope, share, t_prev, share_prev, tau0, seg0, dur, u, u_err, neutral_tau
    cold: jax.Array  # float[N, 2A] changed at events: fade_in, rem
    ints: jax.Array  # int32[N, 3A] clip, retries, age (age counts every frame)
    rows: jax.Array  # ELEMENT_DTYPE[N, A K] the window rows' element indices (elem)
    codes: jax.Array  # uint8[N, 4A + 3AB + 5] status, entry, tried, has_prev; present, adv, released bits; voted, clamped, support_prev
    alive: jax.Array  # bool[N] the living population

    def __getattr__(self, name):
        if name in _RECORD_NAMES:
            return None  # a crowd state does not record (init(record=True) keeps a CharState)
        if name.startswith("__") or name not in _FIELD_NAMES:
            raise AttributeError(f"CrowdState has no field {name!r}")
        return _field(self, name)

    def unpack(self) -> CharState:
        """Every field as its own array (a :class:`CharState` with a leading ``N``)."""
        return unpack_state(self)

    def replace(self, **fields) -> "CrowdState":
        """This state with some fields changed (by name, e.g. ``state.replace(age=...)``)."""
        return pack_state(dataclasses.replace(self.unpack(), **fields))

    @property
    def nbytes_per_character(self) -> dict[str, int]:
        """Bytes per character of each block (and ``alive``)."""
        n = max(self.alive.shape[0], 1)
        return {f.name: int(getattr(self, f.name).nbytes) // n for f in dataclasses.fields(self)}


_FIELD_NAMES = frozenset(name for name, _, _ in STORAGE)
_RECORD_NAMES = frozenset(f.name for f in dataclasses.fields(CharState)) - _FIELD_NAMES - {"alive"}


def _unbits(x, k: int):
    """``uint8[..., A, B]`` -> ``bool[..., A, K]``."""
    r = np.arange(k)
    shifts = jnp.asarray(r % 8, jnp.uint8).reshape((1,) * (x.ndim - 1) + (k,))
    return ((x[..., r // 8] >> shifts) & 1).astype(bool)


def _bits(x):
    """``bool[..., A, K]`` -> ``uint8[..., A, B]``."""
    k = x.shape[-1]
    pad = _row_bytes(k) * 8 - k
    x = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, pad)]).astype(jnp.uint8)
    x = x.reshape(x.shape[:-1] + (-1, 8))
    shifts = jnp.arange(8, dtype=jnp.uint8).reshape((1,) * (x.ndim - 1) + (8,))
    return jnp.sum(x << shifts, axis=-1, dtype=jnp.uint8)


def pack_state(s: CharState) -> CrowdState:
    """A crowd's :class:`CharState` (leading ``N``, or none for one character; not
    recording) -> its stored blocks."""
    if s.w_start is not None:
        raise ValueError("state: a recording state is not packed (it stays a CharState)")
    *lead, a, k = s.elem.shape
    lead = tuple(lead)
    lay = storage_layout(a, k)
    cols = {b: [] for b in BLOCKS}
    for name, (block, _, width, _) in lay.items():
        x = getattr(s, name)
        x = _bits(x) if name in ("present", "adv", "released") else x
        dtype = _BLOCK_DTYPE.get(block, s.u.dtype)
        cols[block].append(x.reshape(lead + (width,)).astype(dtype))
    blocks = {b: jnp.concatenate(c, axis=-1) for b, c in cols.items()}
    alive = s.alive if s.alive is not None else jnp.ones(lead, bool)
    return CrowdState(alive=alive, **blocks)


def _field(p: CrowdState, name: str, lay=None):
    lead = tuple(p.alive.shape)  # (N,) for a crowd; () for one character sliced out of it
    a = p.ints.shape[-1] // 3
    k = p.rows.shape[-1] // a
    block, off, width, shape = (lay or storage_layout(a, k))[name]
    x = getattr(p, block)[..., off:off + width].reshape(lead + shape)
    if name in ("present", "adv", "released"):
        x = _unbits(x, k)
    return x.astype(_FIELD_DTYPE.get(name, x.dtype))


def unpack_state(p: CrowdState) -> CharState:
    """The stored blocks -> a :class:`CharState` with their leading axes (``alive`` included)."""
    a = p.ints.shape[-1] // 3
    lay = storage_layout(a, p.rows.shape[-1] // a)
    return CharState(alive=p.alive, **{name: _field(p, name, lay) for name in lay})

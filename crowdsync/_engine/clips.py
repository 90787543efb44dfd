"""Clips, their support-phase sequences and the padded clip library.

A :class:`Clip` is validated eagerly on the host. A :class:`ClipLibrary` pads many clips
into shared arrays of fixed shape (``C`` clip capacity, ``L`` maximum sequence length), the
way MJX's ``Model`` is shared by every world: it is passed to every character unbatched,
and clips can be added (up to the capacity) without changing any shape, so without
recompiling.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .algebra import NUM_PHASES, Phase

ELEMENT_DTYPE = np.int16  # the crowd engine's bounded element indices (0 .. max_length)
MAX_LENGTH = int(np.iinfo(ELEMENT_DTYPE).max)  # the longest sequence a library may hold


@dataclasses.dataclass(frozen=True, eq=False)
class Clip:
    """One motion and its support-phase sequence.

    Attributes:
      name: a unique name within a library.
      phases: ``int8[L]`` phase codes (no ``ERR``, no two successive equal; for a cyclic
        clip with ``L >= 2`` the last also differs from the first).
      durations: ``float64[L]`` seconds of motion time, each finite and ``> 0``.
      cyclic: whether the clip loops (locomotion) or plays once (a jump).
      tau0: motion time at which the sequence starts, in seconds.
      poses: optional pose data (a :class:`crowdsync.motion.Motion` normalized clip) used for
        sampling; the planner never looks at it.
      fps: optional frame rate of the poses.
    """

    name: str
    phases: np.ndarray
    durations: np.ndarray
    cyclic: bool
    tau0: float = 0.0
    poses: Any = None
    fps: float | None = None

    def __post_init__(self):
        name = self.name
        if not isinstance(name, str) or not name:
            raise TypeError(f"Clip.name: expected a non-empty string, got {name!r}")
        try:
            p = np.asarray(self.phases)
        except (ValueError, TypeError):
            raise TypeError(f"Clip {name!r}: phases {self.phases!r:.80} is not an array of phase codes") from None
        if p.ndim != 1:
            raise ValueError(f"Clip {name!r}: phases must be 1-D, got shape {p.shape}")
        if p.size == 0:
            raise ValueError(f"Clip {name!r}: phases is an empty sequence")
        if not np.issubdtype(p.dtype, np.integer):
            raise TypeError(f"Clip {name!r}: phases must be integer codes, got dtype {p.dtype}")
        bad = np.flatnonzero((p < 0) | (p >= NUM_PHASES))
        if bad.size:
            raise ValueError(
                f"Clip {name!r}: phases[{bad[0]}] = {int(p[bad[0]])} is not a phase code in [0, 4)")
        bad = np.flatnonzero(p == Phase.ERR)
        if bad.size:
            raise ValueError(f"Clip {name!r}: phases[{bad[0]}] is ERR (4), which never appears in a clip")
        same = np.flatnonzero(p[1:] == p[:-1])
        if same.size:
            i = int(same[0])
            raise ValueError(
                f"Clip {name!r}: phases[{i}] and phases[{i + 1}] are both {Phase(int(p[i])).name}; "
                "successive phases must differ (merge the runs)")
        if self.cyclic and p.size >= 2 and p[-1] == p[0]:
            raise ValueError(
                f"Clip {name!r}: phases[{p.size - 1}] and phases[0] are both {Phase(int(p[0])).name}; "
                "a cyclic clip's last phase must differ from its first (merge them)")
        d = np.asarray(self.durations)
        if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)) or d.dtype == np.bool_:
            raise TypeError(
                f"Clip {name!r}: durations must be real numbers (seconds), got {self.durations!r:.80} "
                f"(dtype {d.dtype})")
        d = d.astype(np.float64)
        if d.shape != p.shape:
            raise ValueError(
                f"Clip {name!r}: durations has shape {d.shape}, phases has shape {p.shape}")
        bad = np.flatnonzero(~np.isfinite(d) | (d <= 0))
        if bad.size:
            raise ValueError(
                f"Clip {name!r}: durations[{bad[0]}] = {float(d[bad[0]])!r} must be finite and > 0")
        if not isinstance(self.cyclic, (bool, np.bool_)):
            raise TypeError(f"Clip {name!r}: cyclic must be a bool, got {self.cyclic!r}")
        tau0 = _real(name, "tau0", self.tau0)
        if not math.isfinite(tau0):
            raise ValueError(f"Clip {name!r}: tau0 = {self.tau0!r} must be finite")
        if self.fps is not None:
            fps = _real(name, "fps", self.fps)
            if not (math.isfinite(fps) and fps > 0):
                raise ValueError(f"Clip {name!r}: fps = {self.fps!r} must be finite and > 0")
        p = p.astype(np.int8)
        p.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "phases", p)
        object.__setattr__(self, "durations", d)
        object.__setattr__(self, "cyclic", bool(self.cyclic))
        object.__setattr__(self, "tau0", tau0)

    @property
    def length(self) -> int:
        """Number of elements ``L`` in the sequence."""
        return int(self.phases.size)

    @property
    def total(self) -> float:
        """``Σ L``: the cycle (cyclic) or the sequence's span (non-cyclic), in seconds."""
        return float(self.durations.sum())

    def element(self, e):
        """Extended indexing of element ``e >= 0``.

        Returns:
          ``(phase, duration, votes)``: for a cyclic clip element ``e mod L``; for a
          non-cyclic one ``e`` itself, or past the end (``e >= L``) the last phase, a
          duration of 0 and ``votes = False``.
        """
        e = np.asarray(e)
        if np.any(e < 0):
            raise ValueError(f"Clip {self.name!r}: element index {int(e.min())} is negative")
        n = self.length
        if self.cyclic:
            i = e % n
            return self.phases[i], self.durations[i], np.ones(e.shape, bool)
        past = e >= n
        i = np.minimum(e, n - 1)
        return self.phases[i], np.where(past, 0.0, self.durations[i]), ~past

    def element_start(self, e):
        """Sequence time (seconds after ``tau0``) at which element ``e`` starts.

        For a cyclic clip this is reduced modulo the cycle; past the end of a non-cyclic
        clip it is the sequence's end.
        """
        e = np.asarray(e)
        starts = np.concatenate([[0.0], np.cumsum(self.durations)])
        n = self.length
        if self.cyclic:
            return starts[e % n]
        return starts[np.minimum(e, n)]

    def mirrored(self, name: str | None = None) -> "Clip":
        """The clip with ``RS`` and ``LS`` swapped (poses mirrored if they can be)."""
        swap = np.array([Phase.DS, Phase.LS, Phase.RS, Phase.FL, Phase.ERR], np.int8)
        poses = self.poses
        if poses is not None and hasattr(poses, "mirrored"):
            poses = poses.mirrored()
        return Clip(name or f"{self.name}_mirror", swap[self.phases], self.durations,
                    self.cyclic, self.tau0, poses, self.fps)


def _real(clip: str, field: str, value) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"Clip {clip!r}: {field} must be a real number, got {value!r}")
    return float(value)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LibraryArrays:
    """The padded arrays of a library, as the jitted kernels see them.

    Attributes:
      phases: ``int8[C, L]`` phase codes, padded with the last phase.
      durations: ``float32[C, L]`` element durations, padded with 0.
      starts: ``float32[C, L + 1]`` element start times (cumulative durations).
      length: ``int32[C]`` sequence lengths (0 for an empty slot of the library).
      cyclic: ``bool[C]``.
      total: ``float32[C]`` cycle or span.
      neutral: ``int32[]`` the neutral clip's id, -1 for none (traced: changing it
        compiles nothing new).
    """

    phases: jax.Array
    durations: jax.Array
    starts: jax.Array
    length: jax.Array
    cyclic: jax.Array
    total: jax.Array
    neutral: jax.Array


class ClipLibrary:
    """Clips padded into shared fixed-shape arrays.

    Args:
      clips: the clips, whose names must be unique.
      capacity: how many clips the arrays have room for (default: the number of clips);
        :meth:`add` fills the free rows without changing any shape.
      max_length: the padded sequence length ``L`` (default: the longest clip).
      neutral: name of the neutral clip that takes the weight left over by the actions
        (phase ``DS``, never votes); ``None`` for none.

    Raises:
      ValueError: on duplicate names, a capacity or length too small, or an unknown neutral.
    """

    def __init__(self, clips: Sequence[Clip], *, capacity: int | None = None,
                 max_length: int | None = None, neutral: str | None = None):
        if isinstance(clips, Clip) or isinstance(clips, (str, bytes)):
            raise TypeError(f"clips: expected a sequence of crowdsync.Clip, got {type(clips).__name__}")
        try:
            clips = list(clips)
        except TypeError:
            raise TypeError(f"clips: expected a sequence of crowdsync.Clip, got {type(clips).__name__}") from None
        for i, c in enumerate(clips):
            if not isinstance(c, Clip):
                raise TypeError(f"clips[{i}]: expected a crowdsync.Clip, got {type(c).__name__}")
        names = [c.name for c in clips]
        seen = set()
        for n in names:
            if n in seen:
                raise ValueError(f"clips: duplicate clip name {n!r}")
            seen.add(n)
        if capacity is None:
            capacity = max(len(clips), 1)
        if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < max(len(clips), 1):
            raise ValueError(f"capacity: {capacity!r} must be an integer >= the number of clips ({len(clips)})")
        longest = max((c.length for c in clips), default=1)
        if max_length is None:
            max_length = longest
        if isinstance(max_length, bool) or not isinstance(max_length, (int, np.integer)) or max_length < longest:
            raise ValueError(f"max_length: {max_length!r} must be an integer >= the longest clip ({longest})")
        if max_length > MAX_LENGTH:
            raise ValueError(f"max_length: {max_length!r} exceeds {MAX_LENGTH}, the most that the engine's "
                             f"{np.dtype(ELEMENT_DTYPE).name} element indices hold")
        if neutral is not None and not isinstance(neutral, str):
            raise TypeError(f"neutral: expected a clip name or None, got {neutral!r}")
        if neutral is not None and neutral not in seen:
            raise ValueError(f"neutral: unknown clip name {neutral!r}")
        self._clips = clips
        self._capacity = int(capacity)
        self._max_length = int(max_length)
        self._neutral = neutral
        self._arrays = None

    # --- host-side access -------------------------------------------------------------
    @property
    def clips(self) -> tuple[Clip, ...]:
        return tuple(self._clips)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._clips)

    @property
    def capacity(self) -> int:
        return self._capacity

    @property
    def max_length(self) -> int:
        return self._max_length

    @property
    def neutral(self) -> int:
        """Index of the neutral clip, or -1."""
        return -1 if self._neutral is None else self.index(self._neutral)

    def __len__(self) -> int:
        return len(self._clips)

    def __repr__(self) -> str:
        def one(c):
            ph = " ".join(Phase(int(p)).name for p in c.phases)
            du = ", ".join(f"{d:.4g}" for d in c.durations)
            return f"  {c.name!r}: [{ph}] [{du}] {'cyclic' if c.cyclic else 'once'}"
        body = "\n".join(one(c) for c in self._clips)
        return f"ClipLibrary(capacity={self._capacity}, max_length={self._max_length},\n{body})"

    def __getitem__(self, key) -> Clip:
        return self._clips[self.index(key)]

    def index(self, key) -> int:
        """The clip id of a clip given by name or id; raises ``ValueError`` if unknown."""
        if isinstance(key, (str,)):
            for i, c in enumerate(self._clips):
                if c.name == key:
                    return i
            raise ValueError(f"clip: unknown clip name {key!r} (known: {', '.join(self.names)})")
        if isinstance(key, (bool, np.bool_)) or not isinstance(key, (int, np.integer)):
            raise TypeError(f"clip: expected a clip name or integer id, got {key!r}")
        if not 0 <= int(key) < len(self._clips):
            raise ValueError(f"clip: unknown clip id {int(key)} (library has {len(self._clips)} clips)")
        return int(key)

    def add(self, clip: Clip) -> "ClipLibrary":
        """A new library with ``clip`` appended, same shapes (so nothing recompiles).

        Raises:
          ValueError: if the library is full, the clip is too long or its name is taken.
        """
        if not isinstance(clip, Clip):
            raise TypeError(f"clip: expected a crowdsync.Clip, got {type(clip).__name__}")
        if len(self._clips) >= self._capacity:
            raise ValueError(f"clip: library is full (capacity {self._capacity}); build it with a larger capacity")
        if clip.length > self._max_length:
            raise ValueError(
                f"clip {clip.name!r}: length {clip.length} exceeds the library's max_length {self._max_length}")
        return ClipLibrary(self._clips + [clip], capacity=self._capacity,
                           max_length=self._max_length, neutral=self._neutral)

    @property
    def arrays(self) -> LibraryArrays:
        """The padded device arrays (built once, cached)."""
        if self._arrays is None:
            self._arrays = _pad(self._clips, self._capacity, self._max_length, self.neutral)
        return self._arrays


def _pad(clips: Sequence[Clip], capacity: int, max_length: int, neutral: int = -1) -> LibraryArrays:
    c, n = capacity, max_length
    phases = np.zeros((c, n), np.int8)
    durations = np.zeros((c, n), np.float64)
    starts = np.zeros((c, n + 1), np.float64)
    length = np.zeros((c,), np.int32)
    cyclic = np.zeros((c,), bool)
    for i, clip in enumerate(clips):
        k = clip.length
        phases[i, :k] = clip.phases
        phases[i, k:] = clip.phases[-1]
        durations[i, :k] = clip.durations
        cs = np.concatenate([[0.0], np.cumsum(clip.durations)])
        starts[i, : k + 1] = cs
        starts[i, k + 1:] = cs[-1]
        length[i] = k
        cyclic[i] = clip.cyclic
    total = starts[:, n]
    return LibraryArrays(
        phases=jnp.asarray(phases),
        durations=jnp.asarray(durations, jnp.float32),
        starts=jnp.asarray(starts, jnp.float32),
        length=jnp.asarray(length),
        cyclic=jnp.asarray(cyclic),
        total=jnp.asarray(total, jnp.float32),
        neutral=jnp.asarray(neutral, jnp.int32),
    )


def make_clip(name: str, phases, durations, *, cyclic: bool, tau0: float = 0.0,
              poses: Any = None, fps: float | None = None) -> Clip:
    """Builds a validated :class:`Clip` (phases may be names like ``"RS"`` or codes)."""
    if isinstance(phases, str):
        raise TypeError(f"Clip {name!r}: phases {phases!r} must be a sequence of phase names or codes, not a str")
    p = phases
    if not isinstance(phases, np.ndarray):
        try:
            p = list(phases)
        except TypeError:
            raise TypeError(f"Clip {name!r}: phases {phases!r} is not a sequence of phase codes") from None
        for i, x in enumerate(p):
            if isinstance(x, str):
                if x not in Phase.__members__:
                    raise ValueError(f"Clip {name!r}: phases[{i}] = {x!r} is not a phase name "
                                     f"({', '.join(p.name for p in Phase if p != Phase.ERR)})")
                p[i] = Phase[x]
    try:
        p = np.asarray(p)
    except Exception as e:  # noqa: BLE001 - reported with the field name
        raise TypeError(f"Clip {name!r}: phases {phases!r} is not a sequence of phase codes") from e
    return Clip(name, p, durations, cyclic, tau0, poses, fps)

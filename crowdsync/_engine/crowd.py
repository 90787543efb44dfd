"""The crowd engine: every character advanced by one jitted call per frame.

The clip library is shared (passed unbatched, like MJX's ``Model``); the per-character
state (:class:`crowdsync.CrowdState`: a few blocks with the characters first) is updated in
place (its buffers are donated). Swapping in a library with the same capacity and
``max_length``, or new parameter values, compiles nothing new.
"""

from __future__ import annotations

import dataclasses
import functools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from . import events as EV
from . import fast as F
from . import population as P
from . import state as S
from . import validate as V
from .clips import ClipLibrary


@dataclasses.dataclass(frozen=True)
class CrowdConfig:
    """Static shapes and host-validated defaults of a crowd.

    Attributes:
      slots: action slots per character ``A``.
      window: planned steps after the current one ``nk`` (>= 2).
      idle_step, min_step: seconds (> 0).
      max_start_delay: retries of a pending start (``None``: forever).
      tension: cardinal spline tension in ``[0, 1)``.
      join_vote: an action joining at a step's start votes on that step (a one-shot
        plays its own element durations); False: the paper's frozen durations.
      join_rate: the fastest a joiner plays the step it joins at its start (its
        duration frozen before the join): a longer entry element is held over the next
        steps instead; None: no limit.
    """

    slots: int = 4
    window: int = 5
    idle_step: float = 0.25
    min_step: float = 0.02
    max_start_delay: int | None = 16
    tension: float = 0.0
    join_vote: bool = False
    join_rate: float | None = 1.5

    def __post_init__(self):
        V.check_int("slots", self.slots, minimum=1)
        V.check_int("window", self.window, minimum=2)
        V.check_float("idle_step", self.idle_step, positive=True)
        V.check_float("min_step", self.min_step, positive=True)
        V.check_max_start_delay(self.max_start_delay)
        V.check_tension(self.tension)
        if not isinstance(self.join_vote, (bool, np.bool_)):
            raise TypeError(f"join_vote: expected a bool, got {self.join_vote!r}")
        V.check_join_rate(self.join_rate)

    def params(self, dtype=jnp.float32) -> S.Params:
        return S.Params(idle_step=jnp.asarray(self.idle_step, dtype),
                        min_step=jnp.asarray(self.min_step, dtype),
                        max_start_delay=jnp.asarray(V.check_max_start_delay(self.max_start_delay), jnp.int32),
                        tension=jnp.asarray(self.tension, dtype),
                        join_vote=jnp.asarray(bool(self.join_vote)),
                        join_rate=jnp.asarray(V.check_join_rate(self.join_rate), dtype))


def _frame(lib, prm, clip_tau0, state, cmds, dt, rate, record, buffer, chunk=None, fast=False):
    """One frame for the whole crowd; its cost follows the work (:func:`crowdsync._engine.population.frame`).

    ``fast``: the compiled CPU frame (:mod:`crowdsync._engine.fast`), one custom call in place.

    Every live character takes the cheap quiet path (advance time, evaluate the warp and
    the weights). The characters that cross a step boundary this frame are compacted into
    rounds, run through the boundary step (planning, leaves, frozen durations) or, with
    commands or a start pending, the full frame step (joins too), and scattered back:
    under ``vmap`` a ``lax.cond`` would become a ``select`` and every character would pay
    for planning every frame. A state without
    ``alive`` (not built by :meth:`Crowd.init`) is played as everyone alive.
    """
    def play(st):
        if fast:
            return F.frame(lib, prm, clip_tau0, st, cmds, dt, rate)
        return P.frame(lib, prm, clip_tau0, st, cmds, dt, rate, record, buffer, chunk or rate.shape[0])

    if isinstance(state, S.CrowdState):
        # The compiled frame reads and writes the blocks in place; the XLA engine steps the
        # fields, unpacked from the blocks and packed into them behind optimization barriers
        # (its rounding follows its fusions, and the compiled frame's follows it), and
        # gathers and scatters its rounds' characters as rows of the blocks.
        return play(state)
    if state.alive is not None:
        return play(state)
    s, fr = play(dataclasses.replace(state, alive=jnp.ones(rate.shape, bool)))
    return dataclasses.replace(s, alive=None), fr


@functools.partial(jax.jit, static_argnames=("record", "buffer", "chunk", "fast"), donate_argnums=(3,))
def _crowd_step(lib, prm, clip_tau0, state, cmds, dt, rate, record=False, buffer=None, chunk=None, fast=False):
    return _frame(lib, prm, clip_tau0, state, cmds, dt, rate, record, buffer, chunk, fast)


# ``keep_unused``: ``out`` is never read, and jit would otherwise prune it (and its donation).
@functools.partial(jax.jit, static_argnames=("record", "buffer", "chunk", "fast"), donate_argnums=(3, 7),
                   keep_unused=True)
def _crowd_step_into(lib, prm, clip_tau0, state, cmds, dt, rate, out, record=False, buffer=None, chunk=None,
                     fast=False):
    """:func:`_crowd_step` writing the frame into ``out``'s donated buffers (XLA aliases them)."""
    del out
    return _frame(lib, prm, clip_tau0, state, cmds, dt, rate, record, buffer, chunk, fast)


@functools.partial(jax.jit, static_argnames=("record", "buffer", "chunk", "fast"))
def crowd_run(lib, prm, clip_tau0, state, cmds, dt, rate, record=False, buffer=None, chunk=None, fast=False):
    """Runs ``F`` frames (commands and ``dt`` with a leading ``F`` axis) in one ``lax.scan``.

    A frame with ``dt = 0`` is padding: it leaves the state exactly as it is (its frame
    output is zeros).
    """

    def body(s, x):
        c, d = x
        play = lambda s: _frame(lib, prm, clip_tau0, s, c, d, rate, record, buffer, chunk, fast)  # noqa: E731
        shapes = jax.eval_shape(play, s)[1]
        skip = lambda s: (s, jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes))  # noqa: E731
        return jax.lax.cond(d > 0, play, skip, s)

    return jax.lax.scan(body, state, (cmds, dt))


_pack = jax.jit(S.pack_state)

BACKENDS = ("auto", "xla", "cpu")
RUN_CHUNK = 240  # frames per compiled scan of Crowd.run (shorter runs: the next power of 2)


def _run_chunks(n_frames: int) -> list[tuple[int, int]]:
    """``(start, length)`` of the compiled scans covering ``n_frames`` frames.

    Full chunks of ``RUN_CHUNK`` frames; a shorter run, or the rest of a longer one, is
    padded to ``RUN_CHUNK`` (after full chunks) or to the next power of two (alone), so a
    crowd compiles at most 9 scan lengths whatever frame counts it is given.
    """
    if n_frames <= RUN_CHUNK // 2:
        return [(0, 1 << max(0, (n_frames - 1).bit_length()))]
    return [(k, RUN_CHUNK) for k in range(0, n_frames, RUN_CHUNK)]


@functools.partial(jax.jit, static_argnames=("real", "length"))
def _frames_window(x, start, real, length):
    """Frames ``start .. start + real`` of ``x``, padded with zeros to ``length`` frames."""
    piece = jax.lax.dynamic_slice_in_dim(x, start, real, axis=0)
    return jnp.concatenate([piece, jnp.zeros((length - real,) + x.shape[1:], x.dtype)])


@functools.partial(jax.jit, static_argnames=("n_frames",))
def _concat_frames(pieces, n_frames):
    """The chunks' frames end to end, cut to the frames asked for."""
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n_frames], *pieces)


class Crowd:
    """``N`` characters synchronizing their actions over one shared clip library.

    Args:
      library: the shared :class:`ClipLibrary`.
      num_characters: ``N``.
      slots: action slots per character ``A`` (default 4).
      window: steps planned after the current one (default 5, at least 2).
      idle_step: duration of a step nobody votes on (s, default 0.25).
      min_step: shortest step (s, default 0.02).
      max_start_delay: boundaries a pending start retries before it is dropped (default
        16; 0: only its first try; None: forever).
      tension: warp spline tension in ``[0, 1)`` (default 0).
      join_vote: an action joining at a step's start votes on that step, so a one-shot
        plays its own element durations (default False: the paper's frozen durations).
      join_rate: the fastest an action joining at a step's start plays that step (default
        1.5): where the step keeps the duration frozen before the join, an entry element
        longer than ``join_rate`` times it is held over the following steps (at most the
        window), each playing an equal part; None: no limit (the element is squeezed into
        the step, as in the paper).
      buffer: how many characters one round of the XLA engine's busy work handles at most
        (those crossing a step boundary; the others take a cheap path; the ones with
        commands or a start pending go in rounds a quarter that size). Default
        ``max(64, N // 8)``, capped at ``max(64, N // 32)``; more busy characters take
        more rounds. ``0`` runs the full step for everyone (the plain ``vmap``, for
        comparison).
      chunk: live characters per chunk of the quiet path while some columns are dead
        (default ``max(256, ceil(N / 16))``): the frame's cost follows the live ones.
      backend: ``"auto"`` (default): the compiled CPU frame where it is available (JAX on
        the CPU, a C++ compiler on the machine: it is built once, on first use) for a
        float32, unrecorded, unsharded crowd, else the XLA engine; ``"xla"``: always the
        XLA engine (GPU, differentiable and recording uses; ``buffer`` and ``chunk`` apply
        to it); ``"cpu"``: the compiled frame, or an error when it cannot be built. The two
        give identical integers and floats within rounding (:attr:`fast` says which runs).

    A crowd is a living population: ``N`` is its capacity, and ``state.alive``
    (``bool[N]``) says which characters exist. Characters enter and leave at any frame
    with :meth:`spawn` / :meth:`despawn` (on a state) or ``commands(spawn=, despawn=)``
    (in a frame, as :meth:`crowdsync.LocomotionController.update` passes them); nothing
    recompiles. A dead character's state stays cleared and its frame reports nothing
    (``clip`` -1, everything else 0); commands to it are ignored.

    Example::

        crowd = Crowd(lib, 1000)
        state = crowd.init()
        cmds = crowd.commands(start=mask, clip=ids, priority=1.0, fade_in=0.3)
        state, frame = crowd.step(state, cmds, dt=1 / 60)
    """

    def __init__(self, library: ClipLibrary, num_characters: int, *, slots: int = 4,
                 window: int = 5, idle_step: float = 0.25, min_step: float = 0.02,
                 max_start_delay: int | None = 16, tension: float = 0.0, buffer: int | None = None,
                 join_vote: bool = False, chunk: int | None = None, backend: str = "auto",
                 join_rate: float | None = 1.5):
        if backend not in BACKENDS:
            raise ValueError(f"backend: {backend!r} is not one of {BACKENDS}")
        if backend == "cpu" and not F.available():
            raise F.BuildError(f"backend: 'cpu' asked for, but the compiled CPU frame is not available: {F.reason()}")
        self.backend = backend
        if not isinstance(library, ClipLibrary):
            raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
        self.num_characters = V.check_int("num_characters", num_characters, minimum=1)
        self.config = CrowdConfig(slots, window, idle_step, min_step, max_start_delay, tension, join_vote,
                                  join_rate)
        self._library = library
        self._clip_tau0 = None
        self._cache: dict = {}  # per-frame arguments built once: params, no commands, unit rates
        self._checked: dict = {}  # id -> weakref of the command batches this crowd built and checked
        if buffer is None:
            buffer = max(64, self.num_characters // 8)
        buffer = V.check_int("buffer", buffer, minimum=0)
        self.buffer = buffer if buffer > 0 else None
        if chunk is None:
            chunk = max(256, -(-self.num_characters // 16))
        self.chunk = min(V.check_int("chunk", chunk, minimum=1), self.num_characters)

    # --- configuration -------------------------------------------------------------------
    def _fast_for(self, state: S.CrowdState) -> bool:
        """Whether this state's frames run on the compiled CPU frame (``backend``)."""
        if self.backend == "xla":
            return False
        why = F.supports(state)
        if self.backend == "cpu" and why is not None:
            raise ValueError(f"backend: 'cpu' cannot run this state: {why}")
        return why is None and self.fast

    @property
    def fast(self) -> bool:
        """Whether an unrecorded float32 state of this crowd runs on the compiled CPU frame."""
        return self.backend != "xla" and jax.default_backend() == "cpu" and F.available()

    @property
    def library(self) -> ClipLibrary:
        return self._library

    def set_library(self, library: ClipLibrary) -> None:
        """Swaps the shared library (e.g. after :meth:`ClipLibrary.add`).

        A library of the same capacity and max_length compiles nothing new.
        """
        if not isinstance(library, ClipLibrary):
            raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
        self._library = library
        self._clip_tau0 = None

    def set_params(self, **kw) -> None:
        """Changes ``idle_step``, ``min_step``, ``max_start_delay``, ``tension``, ``join_vote`` or ``join_rate`` (traced:
        nothing recompiles)."""
        self.config = dataclasses.replace(self.config, **kw)
        self._cache.pop("params", None)

    def _cached(self, key, build):
        if key not in self._cache:
            self._cache[key] = build()
        return self._cache[key]

    def _params(self) -> S.Params:
        return self._cached("params", self.config.params)

    @property
    def clip_tau0(self):
        if self._clip_tau0 is None:
            t = np.zeros((self._library.capacity,), np.float32)
            for i, c in enumerate(self._library.clips):
                t[i] = c.tau0
            self._clip_tau0 = jnp.asarray(t)
        return self._clip_tau0

    # --- state and commands ----------------------------------------------------------------
    def init(self, *, record: bool = False, alive=True) -> S.CrowdState | S.CharState:
        """The state of ``N`` idle characters (``T_0 = 0``, nothing playing).

        A :class:`crowdsync.CrowdState`: the fields stored in five blocks with the
        characters first (``state.nbytes_per_character`` gives their sizes); each field
        still reads by name (``state.status``, unpacked). With ``record=True`` a
        :class:`crowdsync.CharState` (every field its own array, plus what step records
        need), which the XLA engine steps.

        Args:
          record: also keep what step records need.
          alive: who lives: True (everyone, default), False (no one: :meth:`spawn` them),
            agent ids or a ``bool[N]`` mask.
        """
        n = self.num_characters
        mask = P.alive_mask(alive, n)
        one = S.init_state(self.config.slots, self.config.window, self.config.params(), record=record)
        state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape).copy(), one)
        state = dataclasses.replace(state, alive=jnp.asarray(mask))
        return state if record else _pack(state)

    def spawn(self, state: S.CrowdState, agents) -> S.CrowdState:
        """Characters enter: their state starts fresh (idle, clocks at 0) and they live.

        A live character spawned again is a new agent in its column (a reset). The
        state's buffers are donated.

        Args:
          agents: agent ids (``int`` or ``int[k]`` in ``[0, N)``) or a ``bool[N]`` mask.

        Raises:
          ValueError, TypeError: naming ``agents`` and the bad value.
        """
        return self._repopulate(state, P.agent_mask("agents", agents, self.num_characters), None)

    def despawn(self, state: S.CrowdState, agents) -> S.CrowdState:
        """Characters leave: their state is cleared (pending starts dropped, nothing plays)
        and they are dead until spawned again (a dead one stays dead). Donates ``state``."""
        return self._repopulate(state, None, P.agent_mask("agents", agents, self.num_characters))

    def _repopulate(self, state, spawn, despawn):
        V.check_state(state, self.num_characters, self.config.slots)
        if state.alive is None:
            raise ValueError("state.alive: None (a state not built by Crowd.init)")
        z = np.zeros(self.num_characters, bool)
        return P.repopulate(state, self._params(), jnp.asarray(z if spawn is None else spawn),
                            jnp.asarray(z if despawn is None else despawn))

    @staticmethod
    def alive(state: S.CrowdState) -> np.ndarray:
        """``bool[N]`` the live characters of ``state`` (on the host)."""
        return np.asarray(state.alive)

    def no_commands(self) -> S.Commands:
        """A command batch that does nothing (built and validated once)."""
        return self._cached("no_commands", self.commands)

    def commands(self, *, start=None, clip=None, priority=1.0, fade_in=0.2, fade_out=0.2,
                 entry="same", stop=None, stop_fade=None, reset=None, spawn=None,
                 despawn=None) -> S.Commands:
        """Builds and validates one frame's command batch (host side, NumPy).

        Args:
          start: ``bool[N, A]`` slots to start an action in (None: none).
          clip: ``int[N, A]`` (or broadcastable) clip ids or a clip name for every start.
          priority: ``float[N, A]`` finite priorities (higher wins).
          fade_in, fade_out: ``float[N, A]`` seconds, finite and >= 0.
          entry: ``"same"`` (default: a cyclic clip enters on the current support's foot),
            ``"first"`` (the paper's: element 0), ``"best"`` (cyclic clips only), or an
            ``int[N, A]`` array of their codes (0, 1, 2), or a ``bool[N, A]`` array that
            is True for ``"best"`` and False for ``"first"``.
          stop: ``bool[N, A]`` slots to stop.
          stop_fade: ``float[N, A]`` the stops' fade-outs; NaN or None for the action's own.
          reset: ``bool[N]`` characters to return to idle.
          spawn, despawn: characters entering / leaving at this frame's start (agent ids
            or ``bool[N]`` masks; see :meth:`spawn`, :meth:`despawn`). A spawned character
            starts fresh, then takes this frame's other commands; a despawned one ignores
            them. Not both for one character.

        Raises:
          ValueError, TypeError: naming the field and the offending value.
        """
        n, a = self.num_characters, self.config.slots
        lib = self._library
        start = np.zeros((n, a), bool) if start is None else V.check_array("start", start, (n, a), "bool")
        clip, priority, fade_in, fade_out, code = V.check_start_fields(
            lib, start, clip, priority, fade_in, fade_out, entry,
            values=lambda name, x, kind: V.check_array(name, x, (n, a), kind),
            where=lambda name, bad: f"{name}{[int(v) for v in np.argwhere(bad)[0]]}")
        stop = np.zeros((n, a), bool) if stop is None else V.check_array("stop", stop, (n, a), "bool")
        sf = V.check_stop_fade(stop_fade, (n, a))
        reset = np.zeros((n,), bool) if reset is None else V.check_array("reset", reset, (n,), "bool")
        spawn = np.zeros((n,), bool) if spawn is None else P.agent_mask("spawn", spawn, n)
        despawn = np.zeros((n,), bool) if despawn is None else P.agent_mask("despawn", despawn, n)
        if (spawn & despawn).any():
            i = int(np.argmax(spawn & despawn))
            raise ValueError(f"despawn[{i}]: agent {i} is also spawned in this frame")
        f32 = lambda x: jax.device_put(np.asarray(x, np.float32))  # noqa: E731  (cast on the host)
        return self._validated(S.Commands(
            reset=jnp.asarray(reset), stop=jnp.asarray(stop), stop_fade=f32(sf),
            start=jnp.asarray(start), clip=jnp.asarray(np.asarray(clip, np.int32)),
            priority=f32(priority), fade_in=f32(fade_in), fade_out=f32(fade_out), entry=jnp.asarray(code),
            spawn=jnp.asarray(spawn), despawn=jnp.asarray(despawn)))

    def _validated(self, cmds: S.Commands) -> S.Commands:
        """Remembers a batch this crowd built (and checked), so a step need not check it again."""
        self._checked[id(cmds)] = weakref.ref(cmds, lambda _, k=id(cmds): self._checked.pop(k, None))
        return cmds

    def _check_commands(self, cmds: S.Commands) -> None:
        """:func:`V.check_commands` of one frame's batch, unless this crowd built it."""
        ref = self._checked.get(id(cmds))
        if ref is None or ref() is not cmds:
            V.check_commands(cmds, self.num_characters, self.config.slots)

    def events(self, *, start=None, clip=None, priority=1.0, fade_in=0.2, fade_out=0.2,
               entry="same", stop=None, stop_fade=None, reset=None, spawn=None, despawn=None,
               capacity=None) -> EV.Events:
        """Builds and validates one frame's requests as a sparse event list (host side).

        Takes :meth:`commands`' arguments with the same meaning, defaults and checks, and
        :meth:`step` plays the result exactly as it plays the dense batch; only the
        requests travel to the device (one row each, padded), not ``N x A`` of every
        field. Besides ``bool[N, A]`` masks, ``start`` and ``stop`` take ``int[k, 2]``
        ``(char, slot)`` pairs, each at most once (a pair given twice raises); the start
        fields are then scalars or one value per pair (``[k]``), ``stop_fade`` likewise.
        ``reset``, ``spawn`` and ``despawn`` take agent ids or ``bool[N]`` masks.

        Args:
          capacity: rows of the list (default: the number of requests rounded up to a
            power of two, at least 64, so that varying counts compile a few shapes).

        Returns:
          :class:`crowdsync.Events` on the device.

        Raises:
          ValueError, TypeError: naming the field and the offending value.
        """
        return EV.make_events(self._library, self.num_characters, self.config.slots, start=start, clip=clip,
                              priority=priority, fade_in=fade_in, fade_out=fade_out, entry=entry, stop=stop,
                              stop_fade=stop_fade, reset=reset, spawn=spawn, despawn=despawn,
                              capacity=capacity)

    # --- stepping --------------------------------------------------------------------------
    def _rate(self, rate):
        n = self.num_characters
        if rate is None:
            return self._cached("unit_rate", lambda: jnp.ones((n,), jnp.float32))
        if isinstance(rate, jax.Array):
            if rate.shape not in ((), (n,)):
                raise ValueError(f"rate: shape {rate.shape} must be () or ({n},)")
            return jnp.broadcast_to(rate.astype(jnp.float32), (n,))
        return jax.device_put(V.check_rate(rate, n).astype(np.float32))  # cast on the host: nothing compiles

    def step(self, state: S.CrowdState, commands: S.Commands | EV.Events | None = None, dt: float = 1 / 60,
             rate=None, *, record: bool = False, out=None):
        """Advances every character by one frame.

        Commands take effect at the frame's start; the returned frame describes the
        characters at its end (``t + dt``). The state's buffers are donated: do not use
        ``state`` after the call.

        Args:
          state: the crowd state from :meth:`init` or a previous step.
          commands: from :meth:`commands`, or :class:`crowdsync.Events` from :meth:`events`
            (None: no command).
          dt: real seconds to advance, > 0.
          rate: ``float[N]`` or scalar playback rates (> 0; default 1). A JAX array is not
            checked on the host: a non-positive or non-finite value is clamped inside jit
            and flagged in ``frame.rate_clamped``.
          record: the state was built with ``init(record=True)``: also return step records.
          out: a previous frame of this crowd (same ``record``): its buffers are donated and
            this frame is written into them (no fresh output allocation). Do not use
            ``out`` after the call (its arrays are deleted).

        Returns:
          ``(state, Frame)`` with a leading ``N`` axis on every field.
        """
        args, fast = self._step_args(state, commands, dt, rate, record)
        if out is not None:
            EV.check_out(out, self.num_characters, self.config.slots, record)
            return _crowd_step_into(*args, out, record=record, buffer=self.buffer, chunk=self.chunk, fast=fast)
        return _crowd_step(*args, record=record, buffer=self.buffer, chunk=self.chunk, fast=fast)

    def _step_args(self, state, commands, dt, rate, record: bool = False):
        """:meth:`step`'s checks and its frame's arguments: ``((library arrays, params,
        clip_tau0, state, commands, dt, rate), fast)`` (also what
        :class:`crowdsync.pose.PosedCrowd` passes its jitted frame)."""
        dt = V.check_float("dt", dt, positive=True)
        V.check_state(state, self.num_characters, self.config.slots, record)
        if commands is None:
            commands = self.no_commands()  # validated when built
        elif isinstance(commands, EV.Events):
            # Scattered in a jit of its own: a new capacity compiles that, not the frame step.
            EV.check_events(commands, self.num_characters, self.config.slots)
            commands = EV.scatter_events(commands, self.num_characters, self.config.slots)
        else:
            self._check_commands(commands)
        return ((self._library.arrays, self._params(), self.clip_tau0, state, commands, np.float32(dt),
                 self._rate(rate)), self._fast_for(state))

    def run(self, state: S.CrowdState, commands: S.Commands, dt: float = 1 / 60, rate=None,
            *, record: bool = False):
        """Runs ``F`` frames in jitted ``lax.scan`` calls (commands with a leading ``F`` axis:
        stacked dense batches, or :class:`crowdsync.Events` from :func:`crowdsync.stack_events`).

        The frames run in chunks of :data:`RUN_CHUNK` (a shorter run: padded to the next
        power of two) with padding frames that change nothing, so new frame counts reuse
        the compiled scans. Returns ``(state, Frame)`` with leading ``F, N`` axes.
        """
        dt = V.check_float("dt", dt, positive=True)
        V.check_state(state, self.num_characters, self.config.slots, record)
        if isinstance(commands, EV.Events):  # one list per frame: EV.stack_events
            n_frames = EV.check_events(commands, self.num_characters, self.config.slots, frames=True)
            commands = EV.scatter_events(commands, self.num_characters, self.config.slots)
        else:
            n_frames = V.check_commands(commands, self.num_characters, self.config.slots, frames=True)
        rate = self._rate(rate)
        chunks = _run_chunks(n_frames)
        pieces = []
        for start, length in chunks:
            real = min(length, n_frames - start)
            cmds = commands if (start, real, length) == (0, n_frames, n_frames) else \
                jax.tree_util.tree_map(lambda x: _frames_window(x, jnp.int32(start), real, length), commands)
            dts = jnp.asarray(np.where(np.arange(length) < real, dt, 0.0).astype(np.float32))
            state, fr = crowd_run(self._library.arrays, self._params(), self.clip_tau0, state, cmds, dts,
                                   rate, record=record, buffer=self.buffer, chunk=self.chunk,
                                   fast=self._fast_for(state))
            pieces.append(fr)
        if len(pieces) == 1 and chunks[0][1] == n_frames:
            return state, pieces[0]
        return state, _concat_frames(pieces, n_frames)

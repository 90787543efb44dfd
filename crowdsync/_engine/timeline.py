"""One character's schedule in, its whole synchronized timeline out.

:func:`synchronize` is the crowd engine's frame step run for one character at
``dt = 1 / fps``: a command at time ``t`` takes effect at frame ``ceil(t·fps - 1e-6)``
(the first frame at or after ``t``), frame ``k`` spans ``[k/fps, (k+1)/fps)`` and reports
the character at its end.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from . import boundary as B
from . import state as S
from . import validate as V
from .algebra import Phase
from .clips import ClipLibrary
from . import fast as F
from .crowd import Crowd, crowd_run

_CHUNK = 240  # frames per compiled scan: every duration reuses the same executable


@dataclasses.dataclass(frozen=True)
class Start:
    """Start ``clip`` in ``slot`` at time ``t`` (seconds).

    ``entry``: the element a cyclic clip enters at. ``"same"`` (default; beyond the
    paper): the one that joins whose phases equal the planned steps' single supports
    most often, so a walk joining a run starts on the run's foot (ties, and nothing to
    match: the smallest that joins). ``"first"`` (the paper's): element 0, waiting for a
    step where it fits. ``"best"``: the smallest that joins. A one-shot starts at 0.
    """

    t: float
    slot: int
    clip: Union[int, str]
    priority: float = 1.0
    fade_in: float = 0.2
    fade_out: float = 0.2
    entry: str = "same"


@dataclasses.dataclass(frozen=True)
class Stop:
    """Stop the action in ``slot`` at time ``t`` (``fade_out`` None: the action's own)."""

    t: float
    slot: int
    fade_out: float | None = None


@dataclasses.dataclass(frozen=True)
class Reset:
    """Drop every action and pending start at time ``t``; a new idle step starts."""

    t: float


Command = Union[Start, Stop, Reset]


@dataclasses.dataclass(frozen=True)
class CommandResult:
    """What became of one command of the schedule.

    Attributes:
      command: the command as given.
      index: its position in the schedule.
      effect_time: the frame time at which it took effect (``ceil(t·fps - 1e-6) / fps``).
      join_time: for a start, when the action joined (None if it never did).
      delay: ``join_time - command.t`` (None if it never joined).
      delay_steps: failed tries before the join (0: joined at its first try).
      dropped: for a start: it never joined and was dropped; for a stop: it was ignored.
      drop_time: when a dropped start was dropped (the end of that frame), else None.
      reason: why it was dropped: ``"slot busy"``, ``"max_start_delay"``,
        ``"stopped while pending"``, ``"reset"``; ``"still pending"`` (not dropped: the
        timeline ended first); for an ignored stop ``"nothing to stop"``; else ``""``.
    """

    command: Command
    index: int
    effect_time: float
    join_time: float | None
    delay: float | None
    delay_steps: int | None
    dropped: bool
    reason: str
    drop_time: float | None = None


@dataclasses.dataclass(frozen=True)
class Timeline:
    """A synchronized timeline (NumPy arrays; ``S`` steps, ``F`` frames, ``A`` slots).

    Steps (the last one is the step still running at the end, ``step_finished`` False):
      step_start ``float64[S]`` real time at which each step began; step_duration
      ``float[S]`` its duration in character time; step_clip ``int32[S, A]`` (-1: slot
      absent); step_element ``int64[S, A]`` unbounded element index (-1: absent);
      step_phase ``int8[S, A]``; step_knot ``float[S, A]`` motion time at the step's knot
      (clip time, including the clip's tau0; for a slot that joined during the step, at
      its join); step_join_offset ``float[S, A]`` character time into the step of that
      knot (0 unless it joined mid-step); step_weight, step_activation ``float[S, A]``
      at the step's start; step_vote, step_share ``float[S, A]`` the frozen votes and
      shares of eq. 6; step_adv, step_held, step_released, step_planned, step_fresh
      ``bool[S, A]``; step_support ``int8[S]`` the combination (released slots as DS);
      step_cut, step_reset (ended by a reset), step_clamped, step_voted, step_finished
      ``bool[S]``; how each step was
      planned: step_rule ``int8[S]`` (1, 2 or 3; 0 for a step never planned, such as the
      first), step_constraint ``int8[S]`` (rule 2's phase), step_candidate ``int8[S, A]``
      the candidates' phases (DS outside step_planned); step_priority ``float[S, A]``.

    Frames:
      frame_time ``float64[F]`` (end of each frame); clip ``int32[F, A]`` (-1 where
      nothing plays); motion_time, weight, activation ``float[F, A]``; phase ``int8[F, A]``;
      neutral ``float[F]`` (the neutral clip's weight); neutral_time ``float[F]`` (its
      motion time, including its tau0: the character's clock since the start or the
      last reset, wrapped to its cycle; 0 without a neutral clip); support ``int8[F]``; footsteps ``int8[F]``; flags
      ``dict[str, bool[F]]`` (pending, released, clamped, overflow, cut, stop_ignored).

    Commands: ``commands`` one :class:`CommandResult` per schedule entry.
    """

    fps: float
    slots: int
    window: int
    clip_names: tuple[str, ...]
    step_start: np.ndarray
    step_duration: np.ndarray
    step_clip: np.ndarray
    step_element: np.ndarray
    step_phase: np.ndarray
    step_knot: np.ndarray
    step_join_offset: np.ndarray
    step_weight: np.ndarray
    step_activation: np.ndarray
    step_vote: np.ndarray
    step_share: np.ndarray
    step_adv: np.ndarray
    step_held: np.ndarray
    step_released: np.ndarray
    step_planned: np.ndarray
    step_fresh: np.ndarray
    step_support: np.ndarray
    step_cut: np.ndarray
    step_reset: np.ndarray
    step_clamped: np.ndarray
    step_voted: np.ndarray
    step_finished: np.ndarray
    step_rule: np.ndarray
    step_constraint: np.ndarray
    step_candidate: np.ndarray
    step_priority: np.ndarray
    frame_time: np.ndarray
    clip: np.ndarray
    motion_time: np.ndarray
    weight: np.ndarray
    activation: np.ndarray
    phase: np.ndarray
    neutral: np.ndarray
    neutral_time: np.ndarray
    support: np.ndarray
    footsteps: np.ndarray
    flags: dict
    commands: tuple

    @property
    def num_steps(self) -> int:
        return int(self.step_start.shape[0])

    def knots(self, max_knots: int | None = None):
        """The warp knots of every action in the timeline, one row per action.

        An action is a run of consecutive steps in which a slot shows the same action.
        Its knots are ``(step start, motion time)`` at each of its steps (a mid-step
        joiner's first knot is at its join) and at the end of its last finished step;
        motion times are unwrapped across the cycle of cyclic clips.

        Returns:
          ``(times float64[B, K], taus float64[B, K], valid bool[B, K], slots int[B])``
          ready for :func:`crowdsync.refine_warp` and :func:`crowdsync.smooth_warp`
          (rows padded to the longest, or to ``max_knots``).
        """
        rows = []
        names = []
        clips_total = None
        for i in range(self.slots):
            s = 0
            while s < self.num_steps:
                if self.step_clip[s, i] < 0:
                    s += 1
                    continue
                first = s
                s += 1
                while s < self.num_steps and self.step_clip[s, i] >= 0 and not self.step_fresh[s, i]:
                    s += 1
                run = range(first, s)
                t = [self.step_start[k] + (self.step_join_offset[k, i] if k == first else 0.0) for k in run]
                y = [float(self.step_knot[k, i]) for k in run]
                shares = [float(self.step_share[k, i]) for k in run]
                last = run[-1]
                if self.step_finished[last]:
                    t.append(self.step_start[last] + self.step_duration[last])
                    y.append(None)
                # Unwrap: each knot is the previous one plus what the step played.
                out_y = [y[0]]
                for k in range(1, len(t)):
                    played = shares[k - 1] * (1.0 - (self.step_join_offset[first, i] / self.step_duration[first]
                                                      if k == 1 and self.step_duration[first] > 0 else 0.0))
                    out_y.append(out_y[-1] + played)
                rows.append((np.asarray(t, np.float64), np.asarray(out_y, np.float64)))
                names.append(i)
        k = max((len(r[0]) for r in rows), default=1)
        if max_knots is not None:
            k = max_knots
        b = len(rows)
        times = np.zeros((b, k))
        taus = np.zeros((b, k))
        valid = np.zeros((b, k), bool)
        for r, (t, y) in enumerate(rows):
            m = min(len(t), k)
            times[r, :m], taus[r, :m], valid[r, :m] = t[:m], y[:m], True
            times[r, m:] = times[r, m - 1] if m else 0.0
            taus[r, m:] = taus[r, m - 1] if m else 0.0
        return times, taus, valid, np.asarray(names, np.int64)

    def to_text(self, max_steps: int | None = 40) -> str:
        """A readable table: one line per step, each slot's clip:element:phase."""
        names = self.clip_names
        lines = [f"{'step':>4} {'start':>7} {'dur':>6}  support  " +
                 "  ".join(f"slot{i:<14}" for i in range(self.slots))]
        rows = range(self.num_steps if max_steps is None else min(self.num_steps, max_steps))
        for s in rows:
            cells = []
            for i in range(self.slots):
                if self.step_clip[s, i] < 0:
                    cells.append(f"{'.':<18}")
                    continue
                mark = "=" if self.step_held[s, i] else ("*" if self.step_fresh[s, i] else " ")
                if self.step_released[s, i]:
                    mark = "!"
                name = names[self.step_clip[s, i]][:8]
                ph = Phase(int(self.step_phase[s, i])).name
                cells.append(f"{mark}{name}:{self.step_element[s, i]}:{ph:<3}".ljust(18))
            flag = ("c" if self.step_cut[s] else " ") + ("m" if self.step_clamped[s] else " ")
            lines.append(f"{s:>4} {self.step_start[s]:7.3f} {self.step_duration[s]:6.3f}  "
                         f"{Phase(int(self.step_support[s])).name:<5}{flag}  " + "  ".join(cells))
        lines.append("(* joined this step, = held, ! released; c cut step, m clamped to min_step)")
        for r in self.commands:
            c = r.command
            kind = type(c).__name__.lower()
            if isinstance(c, Start):
                what = f"start slot {c.slot} {names[c.clip] if isinstance(c.clip, int) else c.clip}"
                if r.dropped:
                    res = f"dropped ({r.reason})"
                else:
                    res = f"joined at {r.join_time:.3f} s (delay {r.delay:.3f} s, {r.delay_steps} failed tries)"
            else:
                what = f"{kind}" + (f" slot {c.slot}" if isinstance(c, Stop) else "")
                res = f"ignored ({r.reason})" if r.dropped else "done"
            lines.append(f"  t={c.t:.3f}  {what}: {res}")
        return "\n".join(lines)

    def __str__(self) -> str:  # pragma: no cover - convenience
        return self.to_text()


def _coerce(cmd, i: int) -> Command:
    if isinstance(cmd, (Start, Stop, Reset)):
        return cmd
    if isinstance(cmd, dict):
        kind = cmd.get("kind")
        rest = {k: v for k, v in cmd.items() if k != "kind"}
        cls = {"start": Start, "stop": Stop, "reset": Reset}.get(kind)
        if cls is None:
            raise ValueError(f"schedule[{i}].kind: {kind!r} must be 'start', 'stop' or 'reset'")
        try:
            return cls(**rest)
        except TypeError as e:
            raise TypeError(f"schedule[{i}]: {e}") from None
    raise TypeError(f"schedule[{i}]: expected Start, Stop, Reset or a dict, got {type(cmd).__name__}")


def synchronize(library: ClipLibrary, schedule: Sequence, *, duration: float, fps: float = 60.0,
                window: int = 5, max_actions: int = 4, idle_step: float = 0.25,
                min_step: float = 0.02, max_start_delay: int | None = 16, tension: float = 0.0,
                rate: float = 1.0, join_vote: bool = False, join_rate: float | None = 1.5,
                backend: str = "auto") -> Timeline:
    """Synchronizes one character's schedule of commands.

    Args:
      library: the clips.
      schedule: :class:`Start`, :class:`Stop` and :class:`Reset` commands (or dicts with
        a ``kind``), at times in ``[0, duration)``.
      duration: seconds to simulate (> 0).
      fps: frames per second (> 0).
      window: planned steps after the current one (>= 2).
      max_actions: action slots ``A``.
      idle_step, min_step, max_start_delay, tension, join_vote, join_rate: see :class:`Crowd`.
      rate: playback rate (> 0).
      backend: ``"auto"`` (default): the compiled CPU frame where it is available (the
        crowd's, see :class:`Crowd`), stepped frame by frame with nothing to compile, else
        the XLA engine (its first call compiles for tens of seconds); ``"xla"``: always the
        XLA engine; ``"cpu"``: the compiled frame, or an error when it is not available.
        Both give the same timeline.

    Returns:
      A :class:`Timeline`.

    Raises:
      ValueError, TypeError: on bad input, naming the field and the value.
    """
    if not isinstance(library, ClipLibrary):
        raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
    duration = V.check_float("duration", duration, positive=True)
    fps = V.check_float("fps", fps, positive=True)
    rate = V.check_float("rate", rate, positive=True)
    max_actions = V.check_int("max_actions", max_actions, minimum=1)
    if isinstance(schedule, (str, bytes, Start, Stop, Reset, dict)):
        raise TypeError(f"schedule: expected a sequence of Start, Stop and Reset commands, got {type(schedule).__name__}")
    try:
        schedule = list(schedule)
    except TypeError:
        raise TypeError(f"schedule: expected a sequence of Start, Stop and Reset commands, "
                        f"got {type(schedule).__name__}") from None
    crowd = Crowd(library, 1, slots=max_actions, window=window, idle_step=idle_step,
                  min_step=min_step, max_start_delay=max_start_delay, tension=tension, join_vote=join_vote,
                  join_rate=join_rate, backend=backend)
    a = crowd.config.slots
    n_frames = max(1, int(math.ceil(duration * fps - 1e-9)))
    cmds = [_coerce(c, i) for i, c in enumerate(schedule)]
    arrays, host_dropped, effect = _command_arrays(library, cmds, a, fps, duration, n_frames)
    if _compiled(crowd):
        frames, current = _run_compiled(crowd, arrays, fps, rate)
        return _build(library, crowd, cmds, arrays, host_dropped, effect, frames, current, fps, n_frames)

    state = crowd.init(record=True)
    prm = crowd.config.params()
    lib = library.arrays
    pieces = []
    n_chunks = -(-n_frames // _CHUNK)
    pad = n_chunks * _CHUNK - n_frames
    full = {k: np.concatenate([v, np.zeros((pad,) + v.shape[1:], v.dtype)]) if pad else v for k, v in arrays.items()}
    full["stop_fade"][n_frames:] = -1.0
    rate_arr = jnp.full((1,), rate, jnp.float32)
    dts = np.where(np.arange(n_chunks * _CHUNK) < n_frames, 1.0 / fps, 0.0).astype(np.float32)
    for c in range(n_chunks):
        sl = slice(c * _CHUNK, (c + 1) * _CHUNK)
        batch = S.Commands(**{k: jnp.asarray(v[sl][:, None]) for k, v in full.items()})
        state, fr = crowd_run(lib, prm, crowd.clip_tau0, state, batch, jnp.asarray(dts[sl]),
                               rate_arr, record=True)
        pieces.append(jax.tree_util.tree_map(lambda x: np.asarray(x[:, 0]), fr))
    frames = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, 0)[:n_frames], *pieces)
    last = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), state)
    current = jax.tree_util.tree_map(
        np.asarray, B.step_record(jax.tree_util.tree_map(jnp.asarray, last), lib,
                                  jnp.asarray(last.u), jnp.zeros((), bool)))
    return _build(library, crowd, cmds, arrays, host_dropped, effect, frames, current, fps, n_frames)


def _compiled(crowd: Crowd) -> bool:
    """Whether the timeline is recorded on the compiled CPU frame (``crowd.backend``)."""
    if crowd.backend == "xla":
        return False
    why = F.supports(crowd.init()) if crowd.fast else F.reason()
    if why is None and not F.records_available():
        why = "the compiled frame's library cannot record"
    if crowd.backend == "cpu" and why is not None:
        raise ValueError(f"backend: 'cpu' cannot record this timeline: {why}")
    return why is None


def _run_compiled(crowd: Crowd, arrays, fps, rate):
    """The frames and the current step's record of one character on the compiled frame."""
    cmds = {k: v[:, None] for k, v in arrays.items()}
    frames, records, current = F.run_recorded(crowd.library.arrays, crowd.config.params(), crowd.clip_tau0,
                                              crowd.init(), cmds, np.float32(1.0 / fps),
                                              np.full((1,), rate, np.float32))
    rec = S.StepRecord(**{k: v[:, 0] for k, v in records.items()})
    fr = S.Frame(**{k: v[:, 0] for k, v in frames.items() if k not in ("join_offset", "join_failed")},
                 records=rec, join_offset=frames["join_offset"][:, 0], join_failed=frames["join_failed"][:, 0])
    return fr, S.StepRecord(**{k: v[0] for k, v in current.items()})


def _command_arrays(library, cmds, a, fps, duration, n_frames):
    f = n_frames
    arr = dict(reset=np.zeros((f,), bool), stop=np.zeros((f, a), bool),
               stop_fade=-np.ones((f, a), np.float32), start=np.zeros((f, a), bool),
               clip=np.zeros((f, a), np.int32), priority=np.zeros((f, a), np.float32),
               fade_in=np.zeros((f, a), np.float32), fade_out=np.zeros((f, a), np.float32),
               entry=np.zeros((f, a), np.int8))
    host_dropped = {}
    effect = []
    for i, c in enumerate(cmds):
        t = V.check_float(f"schedule[{i}].t", c.t)
        if not 0 <= t < duration:
            raise ValueError(f"schedule[{i}].t: {c.t!r} must be in [0, duration={duration})")
        k = int(math.ceil(t * fps - 1e-6))
        k = min(max(k, 0), f - 1)
        effect.append(k)
        if isinstance(c, Reset):
            arr["reset"][k] = True
            continue
        slot = V.check_int(f"schedule[{i}].slot", c.slot, minimum=0)
        if slot >= a:
            raise ValueError(f"schedule[{i}].slot: {slot} is outside [0, {a})")
        if isinstance(c, Stop):
            fo = -1.0 if c.fade_out is None else V.check_float(
                f"schedule[{i}].fade_out", c.fade_out, nonnegative=True)
            if arr["stop"][k, slot]:
                host_dropped[i] = "nothing to stop"
                continue
            arr["stop"][k, slot] = True
            arr["stop_fade"][k, slot] = fo
            continue
        try:
            clip_id = library.index(c.clip)
        except (ValueError, TypeError) as e:
            msg = str(e).removeprefix("clip: ")
            raise type(e)(f"schedule[{i}].clip: {msg}") from None
        clip = library.clips[clip_id]
        pr = V.check_float(f"schedule[{i}].priority", c.priority)
        fi = V.check_float(f"schedule[{i}].fade_in", c.fade_in, nonnegative=True)
        fo = V.check_float(f"schedule[{i}].fade_out", c.fade_out, nonnegative=True)
        entry = V.check_entry(c.entry, clip.cyclic, clip.name, name=f"schedule[{i}].entry")
        if arr["start"][k, slot]:
            host_dropped[i] = "slot busy"
            continue
        arr["start"][k, slot] = True
        arr["clip"][k, slot] = clip_id
        arr["priority"][k, slot] = pr
        arr["fade_in"][k, slot] = fi
        arr["fade_out"][k, slot] = fo
        arr["entry"][k, slot] = entry
    return arr, host_dropped, effect


def _build(library, crowd, cmds, arrays, host_dropped, effect, frames, current, fps, n_frames):
    a = crowd.config.slots
    frame_start = np.arange(n_frames, dtype=np.float64) / fps
    rec = frames.records
    valid = rec.valid  # [F, 9]
    fi, ri = np.nonzero(valid)
    take = lambda x: x[fi, ri]  # noqa: E731
    ends = frame_start[fi] + take(rec.offset).astype(np.float64)
    cur = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], current)
    cat = lambda x, y: np.concatenate([take(x), y], 0)  # noqa: E731
    r = jax.tree_util.tree_map(cat, rec, cur)
    n_steps = r.duration.shape[0]
    # Step starts: 0, then each step's end (a reset ends a step at its frame's start).
    starts = np.zeros((n_steps,), np.float64)
    starts[1:] = ends
    present = r.present
    clip = np.where(present, r.clip, -1).astype(np.int32)
    elem = np.full((n_steps, a), -1, np.int64)
    held = np.zeros((n_steps, a), bool)
    tau0 = np.array([c.tau0 for c in library.clips] + [0.0] * (library.capacity - len(library)))
    for i in range(a):
        prev = -1
        for s in range(n_steps):
            if not present[s, i]:
                prev = -1
                continue
            if r.fresh[s, i] or prev < 0:
                e = int(r.elem[s, i])
            elif r.adv[s, i]:
                e = prev + 1
            else:
                e = prev
                held[s, i] = True
            elem[s, i] = e
            prev = e
    knot = np.where(present, r.tau0 + tau0[np.clip(r.clip, 0, len(tau0) - 1)], 0.0)
    finished = np.ones((n_steps,), bool)
    finished[-1] = False
    fr = frames
    results = _command_results(cmds, arrays, host_dropped, effect, fr, frame_start, fps, a)
    return Timeline(
        fps=fps, slots=a, window=crowd.config.window, clip_names=library.names,
        step_start=starts, step_duration=r.duration, step_clip=clip, step_element=elem,
        step_phase=np.where(present, r.phase, 0).astype(np.int8), step_knot=knot,
        step_join_offset=np.where(present, r.seg0, 0.0), step_weight=r.weight,
        step_activation=r.activation, step_vote=r.vote, step_share=r.share, step_adv=r.adv & present,
        step_held=held, step_released=r.released & present, step_planned=r.planned,
        step_fresh=r.fresh & present, step_support=r.support, step_cut=r.cut, step_reset=r.reset,
        step_clamped=r.clamped, step_voted=r.voted, step_finished=finished,
        step_rule=r.rule, step_constraint=r.constraint, step_candidate=r.candidate,
        step_priority=r.priority,
        frame_time=frame_start + 1.0 / fps, clip=fr.clip, motion_time=fr.motion_time,
        weight=fr.weight, activation=fr.activation, phase=fr.phase, neutral=fr.neutral, neutral_time=fr.neutral_time,
        support=fr.support, footsteps=fr.footsteps,
        flags=dict(pending=fr.pending, released=fr.released, clamped=fr.clamped,
                   overflow=fr.overflow, cut=fr.cut, stop_ignored=fr.stop_ignored),
        commands=tuple(results))


def _command_results(cmds, arrays, host_dropped, effect, fr, frame_start, fps, a):
    n_frames = frame_start.shape[0]
    # Status of each slot at each frame's start (after the previous frame).
    status_before = np.concatenate([np.zeros((1, a), np.int8), fr.status[:-1]], 0)
    out = []
    for i, c in enumerate(cmds):
        k = effect[i]
        et = frame_start[k]
        if i in host_dropped:
            out.append(CommandResult(c, i, et, None, None, None, True, host_dropped[i]))
            continue
        if isinstance(c, Reset):
            out.append(CommandResult(c, i, et, None, None, None, False, ""))
            continue
        if isinstance(c, Stop):
            st = status_before[k, c.slot] if not arrays["reset"][k] else S.FREE
            ignored = st in (S.FREE, S.STOPPING, S.LEAVING)
            out.append(CommandResult(c, i, et, None, None, None, bool(ignored),
                                     "nothing to stop" if ignored else ""))
            continue
        slot = c.slot
        st = S.FREE if arrays["reset"][k] else status_before[k, slot]
        if st != S.FREE and not (arrays["stop"][k, slot] and st == S.PENDING):
            out.append(CommandResult(c, i, et, None, None, None, True, "slot busy"))
            continue
        join_t = None
        reason = "still pending"
        failed = None
        drop_t = None
        for j in range(k, n_frames):
            if j > k and arrays["reset"][j]:
                reason, drop_t = "reset", frame_start[j]
                break
            if j > k and arrays["stop"][j, slot] and status_before[j, slot] == S.PENDING:
                reason, drop_t = "stopped while pending", frame_start[j]
                break
            if fr.joined[j, slot]:
                join_t = frame_start[j] + float(fr.join_offset[j, slot])
                failed = int(fr.join_failed[j, slot])
                break
            if fr.dropped[j, slot] and fr.status[j, slot] != S.PENDING:
                reason, drop_t = "max_start_delay", frame_start[j] + 1.0 / fps
                break
        if join_t is not None:
            out.append(CommandResult(c, i, et, join_t, join_t - float(c.t), failed, False, ""))
        else:
            out.append(CommandResult(c, i, et, None, None, None, reason != "still pending", reason, drop_t))
    return out

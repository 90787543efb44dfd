"""Bad input at every public entry point (SPEC §9): the error names the field and the value.

One parametrized table: each row calls one entry point with one bad value and checks the
exception type (``ValueError``/``TypeError``, or ``cs.motion.MotionFileError`` for files) and that
the message contains the field's name and the offending value. Clip and library
construction, ``synchronize`` and its schedule, ``Crowd(...)``, ``Crowd.commands``,
``Crowd.step``/``run`` (``dt``, ``rate``, the batch and the state), the warp functions, the
BVH and ASF/AMC readers, and the command line. A row marked ``xfail(strict=True)`` is a
gap in a file this suite's author does not own; its reason says the fix.

Nothing here compiles the crowd engine: every check runs on the host before the jitted
step (the rows that reach ``jax.vmap`` fail while tracing, before any compile).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable

import jax.numpy as jnp
import numpy as np
import pytest

import crowdsync as cs
from crowdsync._cli.main import main as cli_main

LIB = cs.builtin_library()
WALK = LIB["walk"]
N, A = 2, 4
CROWD = cs.Crowd(LIB, N, slots=A)
START = np.zeros((N, A), bool)
START[0, 0] = True
NAN, INF = float("nan"), float("inf")
KNOTS = np.array([[0.0, 1.0, 2.0, 3.0]])
VALID = np.ones((1, 4), bool)

# A small valid BVH: a root with 6 channels and one leg joint, two frames.
BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 1 -1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -8 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
0 17 0 0 0 0 0 0 0
0 17 1 0 0 0 10 0 0
"""

ASF = """:version 1.10
:name t
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
   test skeleton
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0 -1 0
     length 7
     axis 0 0 0 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
:hierarchy
  begin
    root lfemur
  end
"""

AMC = """:FULLY-SPECIFIED
:DEGREES
1
root 0 17 0 0 0 0
lfemur 10 0 0
2
root 0 17 0 0 0 0
lfemur 20 0 0
"""


def _sync(schedule=(), **kw):
    kw.setdefault("duration", 1.0)
    return cs.synchronize(LIB, schedule, **kw)


def _cmds(**kw):
    return CROWD.commands(**kw)


def _step(**kw):
    return CROWD.step(CROWD.init(), None, **kw)


def _run(commands, **kw):
    return CROWD.run(CROWD.init(), commands, **kw)


def _frames(k: int = 3):
    """``k`` empty batches stacked on a leading frame axis (what ``Crowd.run`` takes)."""
    one = CROWD.commands()
    return cs.Commands(**{f.name: jnp.stack([getattr(one, f.name)] * k) for f in dataclasses.fields(one)})


def _asf_amc(tmp: pathlib.Path, asf: str = ASF, amc: str = AMC, **kw):
    (tmp / "t.asf").write_text(asf)
    (tmp / "t_01.amc").write_text(amc)
    return cs.motion.read_asf_amc(tmp / "t.asf", tmp / "t_01.amc", **kw)


def _bvh(text: str):
    return cs.motion.parse_bvh(text, filename="bad.bvh")


@dataclasses.dataclass(frozen=True)
class Row:
    """One bad input: ``call(tmp)`` must raise ``error`` with every ``says`` in its message."""

    id: str
    call: Callable
    error: type
    says: tuple[str, ...]
    mark: object = None


R = Row
ROWS = [
    # --- clips ------------------------------------------------------------------------
    R("clip-empty", lambda t: cs.make_clip("c", [], [], cyclic=False), ValueError, ("phases", "empty")),
    R("clip-err-phase", lambda t: cs.make_clip("c", ["RS", "ERR"], [1, 1], cyclic=False), ValueError,
      ("phases[1]", "ERR")),
    R("clip-code-5", lambda t: cs.make_clip("c", [0, 5], [1, 1], cyclic=False), ValueError, ("phases[1]", "5")),
    R("clip-code-negative", lambda t: cs.make_clip("c", [-1, 0], [1, 1], cyclic=False), ValueError,
      ("phases[0]", "-1")),
    R("clip-unknown-phase-name", lambda t: cs.make_clip("c", ["RS", "XS"], [1, 1], cyclic=False), ValueError,
      ("phases[1]", "'XS'")),
    R("clip-float-phases", lambda t: cs.Clip("c", np.array([0.0, 1.0]), np.ones(2), False), TypeError,
      ("phases", "float64")),
    R("clip-bool-phases", lambda t: cs.Clip("c", np.array([True, False]), np.ones(2), False), TypeError,
      ("phases", "bool")),
    R("clip-2d-phases", lambda t: cs.make_clip("c", [[0, 1]], [[1, 1]], cyclic=False), ValueError,
      ("phases", "(1, 2)")),
    R("clip-equal-successive", lambda t: cs.make_clip("c", ["RS", "DS", "DS"], [1, 1, 1], cyclic=False),
      ValueError, ("phases[1]", "phases[2]", "DS")),
    R("clip-cyclic-wrap-equal", lambda t: cs.make_clip("c", ["DS", "RS", "DS"], [1, 1, 1], cyclic=True),
      ValueError, ("phases[2]", "phases[0]", "DS")),
    R("clip-duration-zero", lambda t: cs.make_clip("c", ["RS", "DS"], [0.5, 0.0], cyclic=False), ValueError,
      ("durations[1]", "0.0")),
    R("clip-duration-negative", lambda t: cs.make_clip("c", ["RS", "DS"], [-0.5, 1], cyclic=False), ValueError,
      ("durations[0]", "-0.5")),
    R("clip-duration-nan", lambda t: cs.make_clip("c", ["RS", "DS"], [0.5, NAN], cyclic=False), ValueError,
      ("durations[1]", "nan")),
    R("clip-duration-inf", lambda t: cs.make_clip("c", ["RS", "DS"], [INF, 1], cyclic=False), ValueError,
      ("durations[0]", "inf")),
    R("clip-duration-str", lambda t: cs.make_clip("c", ["RS", "DS"], ["a", 1], cyclic=False), TypeError,
      ("durations", "'a'")),
    R("clip-duration-shape", lambda t: cs.make_clip("c", ["RS", "DS"], [1, 1, 1], cyclic=False), ValueError,
      ("durations", "(3,)")),
    R("clip-cyclic-not-bool", lambda t: cs.make_clip("c", ["RS", "DS"], [1, 1], cyclic=1), TypeError,
      ("cyclic", "1")),
    R("clip-tau0-nan", lambda t: cs.make_clip("c", ["RS", "DS"], [1, 1], cyclic=False, tau0=NAN), ValueError,
      ("tau0", "nan")),
    R("clip-tau0-str", lambda t: cs.make_clip("c", ["RS", "DS"], [1, 1], cyclic=False, tau0="x"), TypeError,
      ("tau0", "'x'")),
    R("clip-fps-zero", lambda t: cs.make_clip("c", ["RS", "DS"], [1, 1], cyclic=False, fps=0), ValueError,
      ("fps", "0")),
    R("clip-name-empty", lambda t: cs.make_clip("", ["RS"], [1], cyclic=True), TypeError, ("name", "''")),
    R("clip-element-negative", lambda t: WALK.element(-3), ValueError, ("element index", "-3")),
    # --- libraries ----------------------------------------------------------------------
    R("library-duplicate-name", lambda t: cs.ClipLibrary([WALK, WALK]), ValueError, ("duplicate", "'walk'")),
    R("library-not-clips", lambda t: cs.ClipLibrary([WALK, "run"]), TypeError, ("clips[1]", "str")),
    R("library-not-a-sequence", lambda t: cs.ClipLibrary(3), TypeError, ("clips", "int")),
    R("library-capacity-small", lambda t: cs.ClipLibrary([WALK], capacity=0), ValueError, ("capacity", "0")),
    R("library-max-length-small", lambda t: cs.ClipLibrary([WALK], max_length=2), ValueError,
      ("max_length", "2")),
    R("library-max-length-int16", lambda t: cs.ClipLibrary([WALK], max_length=40000), ValueError,
      ("max_length", "40000", "32767")),
    R("library-unknown-neutral", lambda t: cs.ClipLibrary([WALK], neutral="stand"), ValueError,
      ("neutral", "'stand'")),
    R("library-full", lambda t: cs.ClipLibrary([WALK]).add(LIB["run"]), ValueError, ("full", "capacity 1")),
    R("library-add-not-clip", lambda t: cs.ClipLibrary([WALK], capacity=2).add("run"), TypeError,
      ("clip", "str")),
    R("library-unknown-name", lambda t: LIB.index("fly"), ValueError, ("clip", "'fly'")),
    R("library-unknown-id", lambda t: LIB.index(42), ValueError, ("clip", "42")),
    R("library-id-float", lambda t: LIB.index(1.0), TypeError, ("clip", "1.0")),
    # --- synchronize and its schedule -------------------------------------------------------
    R("sync-duration-zero", lambda t: _sync(duration=0.0), ValueError, ("duration", "0.0")),
    R("sync-duration-nan", lambda t: _sync(duration=NAN), ValueError, ("duration", "nan")),
    R("sync-fps-negative", lambda t: _sync(fps=-60.0), ValueError, ("fps", "-60.0")),
    R("sync-rate-zero", lambda t: _sync(rate=0.0), ValueError, ("rate", "0.0")),
    R("sync-rate-inf", lambda t: _sync(rate=INF), ValueError, ("rate", "inf")),
    R("sync-window-1", lambda t: _sync(window=1), ValueError, ("window", "1")),
    R("sync-window-float", lambda t: _sync(window=5.0), TypeError, ("window", "5.0")),
    R("sync-max-actions-0", lambda t: _sync(max_actions=0), ValueError, ("max_actions", "0")),
    R("sync-tension-1", lambda t: _sync(tension=1.0), ValueError, ("tension", "1.0")),
    R("sync-tension-negative", lambda t: _sync(tension=-0.2), ValueError, ("tension", "-0.2")),
    R("sync-tension-nan", lambda t: _sync(tension=NAN), ValueError, ("tension", "nan")),
    R("sync-idle-step-0", lambda t: _sync(idle_step=0.0), ValueError, ("idle_step", "0.0")),
    R("sync-min-step-negative", lambda t: _sync(min_step=-0.01), ValueError, ("min_step", "-0.01")),
    R("sync-max-start-delay-negative", lambda t: _sync(max_start_delay=-1), ValueError,
      ("max_start_delay", "-1")),
    R("sync-max-start-delay-float", lambda t: _sync(max_start_delay=2.5), TypeError, ("max_start_delay", "2.5")),
    R("sync-max-start-delay-bool", lambda t: _sync(max_start_delay=True), TypeError,
      ("max_start_delay", "True")),
    R("sync-library-not-library", lambda t: cs.synchronize([WALK], [], duration=1.0), TypeError,
      ("library", "list")),
    R("sync-schedule-none", lambda t: _sync(None), TypeError, ("schedule", "NoneType")),
    R("sync-schedule-item", lambda t: _sync([3]), TypeError, ("schedule[0]", "int")),
    R("sync-schedule-kind", lambda t: _sync([dict(kind="go", t=0.0)]), ValueError, ("schedule[0].kind", "'go'")),
    R("sync-time-at-duration", lambda t: _sync([cs.Start(1.0, 0, "walk")]), ValueError,
      ("schedule[0].t", "1.0")),
    R("sync-time-negative", lambda t: _sync([cs.Start(-0.5, 0, "walk")]), ValueError, ("schedule[0].t", "-0.5")),
    R("sync-time-nan", lambda t: _sync([cs.Stop(NAN, 0)]), ValueError, ("schedule[0].t", "nan")),
    R("sync-slot-out-of-range", lambda t: _sync([cs.Start(0.0, 4, "walk")]), ValueError,
      ("schedule[0].slot", "4")),
    R("sync-slot-negative", lambda t: _sync([cs.Stop(0.0, -1)]), ValueError, ("schedule[0].slot", "-1")),
    R("sync-unknown-clip-name", lambda t: _sync([cs.Start(0.0, 0, "fly")]), ValueError,
      ("schedule[0].clip", "'fly'")),
    R("sync-unknown-clip-id", lambda t: _sync([cs.Start(0.0, 0, len(LIB))]), ValueError,
      ("schedule[0].clip", str(len(LIB)))),
    R("sync-fade-in-negative", lambda t: _sync([cs.Start(0.0, 0, "walk", fade_in=-0.1)]), ValueError,
      ("schedule[0].fade_in", "-0.1")),
    R("sync-fade-out-inf", lambda t: _sync([cs.Start(0.0, 0, "walk", fade_out=INF)]), ValueError,
      ("schedule[0].fade_out", "inf")),
    R("sync-stop-fade-negative", lambda t: _sync([cs.Stop(0.0, 0, fade_out=-1.0)]), ValueError,
      ("schedule[0].fade_out", "-1.0")),
    R("sync-priority-nan", lambda t: _sync([cs.Start(0.0, 0, "walk", priority=NAN)]), ValueError,
      ("schedule[0].priority", "nan")),
    R("sync-entry-unknown", lambda t: _sync([cs.Start(0.0, 0, "walk", entry="last")]), ValueError,
      ("schedule[0].entry", "'last'")),
    R("sync-entry-best-non-cyclic", lambda t: _sync([cs.Start(0.0, 0, "jump", entry="best")]), ValueError,
      ("schedule[0].entry", "'best'", "'jump'")),
    # --- Crowd(...) -------------------------------------------------------------------------
    R("crowd-library", lambda t: cs.Crowd([WALK], 4), TypeError, ("library", "list")),
    R("crowd-num-characters-0", lambda t: cs.Crowd(LIB, 0), ValueError, ("num_characters", "0")),
    R("crowd-num-characters-float", lambda t: cs.Crowd(LIB, 2.0), TypeError, ("num_characters", "2.0")),
    R("crowd-slots-0", lambda t: cs.Crowd(LIB, 2, slots=0), ValueError, ("slots", "0")),
    R("crowd-window-1", lambda t: cs.Crowd(LIB, 2, window=1), ValueError, ("window", "1")),
    R("crowd-idle-step-inf", lambda t: cs.Crowd(LIB, 2, idle_step=INF), ValueError, ("idle_step", "inf")),
    R("crowd-min-step-0", lambda t: cs.Crowd(LIB, 2, min_step=0.0), ValueError, ("min_step", "0.0")),
    R("crowd-max-start-delay-negative", lambda t: cs.Crowd(LIB, 2, max_start_delay=-3), ValueError,
      ("max_start_delay", "-3")),
    R("crowd-tension-1.5", lambda t: cs.Crowd(LIB, 2, tension=1.5), ValueError, ("tension", "1.5")),
    R("crowd-buffer-negative", lambda t: cs.Crowd(LIB, 2, buffer=-1), ValueError, ("buffer", "-1")),
    R("crowd-join-rate-below-1", lambda t: cs.Crowd(LIB, 2, join_rate=0.5), ValueError, ("join_rate", "0.5")),
    R("crowd-join-rate-inf", lambda t: cs.Crowd(LIB, 2, join_rate=INF), ValueError, ("join_rate", "inf")),
    R("crowd-join-rate-str", lambda t: cs.Crowd(LIB, 2, join_rate="2"), TypeError, ("join_rate", "'2'")),
    R("crowd-set-params-tension", lambda t: cs.Crowd(LIB, 2).set_params(tension=1.0), ValueError,
      ("tension", "1.0")),
    R("crowd-set-library", lambda t: cs.Crowd(LIB, 2).set_library([WALK]), TypeError, ("library", "list")),
    # --- Crowd.commands ------------------------------------------------------------------------
    R("commands-start-int", lambda t: _cmds(start=np.ones((N, A), int), clip=0), TypeError, ("start", "int64")),
    R("commands-start-shape", lambda t: _cmds(start=np.ones((3, A), bool), clip=0), ValueError,
      ("start", "(3, 4)")),
    R("commands-clip-missing", lambda t: _cmds(start=START), ValueError, ("clip", "None")),
    R("commands-clip-unknown-id", lambda t: _cmds(start=START, clip=len(LIB)), ValueError,
      ("clip[0, 0]", str(len(LIB)))),
    R("commands-clip-negative", lambda t: _cmds(start=START, clip=-1), ValueError, ("clip[0, 0]", "-1")),
    R("commands-clip-unknown-name", lambda t: _cmds(start=START, clip="fly"), ValueError, ("clip", "'fly'")),
    R("commands-clip-float", lambda t: _cmds(start=START, clip=1.0), TypeError, ("clip", "float64")),
    R("commands-priority-nan", lambda t: _cmds(start=START, clip=0, priority=NAN), ValueError,
      ("priority[0, 0]", "nan")),
    R("commands-priority-beyond-float32", lambda t: _cmds(start=START, clip=0, priority=1e39), ValueError,
      ("priority[0, 0]", "1e+39", "float32")),
    R("commands-priority-str", lambda t: _cmds(start=START, clip=0, priority="high"), TypeError,
      ("priority", "<U4")),
    R("commands-fade-in-negative", lambda t: _cmds(start=START, clip=0, fade_in=-0.25), ValueError,
      ("fade_in[0, 0]", "-0.25")),
    R("commands-fade-out-inf", lambda t: _cmds(start=START, clip=0, fade_out=INF), ValueError,
      ("fade_out[0, 0]", "inf")),
    R("commands-entry-unknown", lambda t: _cmds(start=START, clip=0, entry="last"), ValueError,
      ("entry", "'last'")),
    R("commands-entry-best-non-cyclic", lambda t: _cmds(start=START, clip=LIB.index("jump"), entry="best"),
      ValueError, ("entry[0, 0]", "'best'", "'jump'")),
    R("commands-entry-int-array", lambda t: _cmds(start=START, clip=0, entry=np.full((N, A), 5)), ValueError,
      ("entry", "5 is not an entry code")),
    R("commands-stop-int", lambda t: _cmds(stop=np.ones((N, A), np.int8)), TypeError, ("stop", "int8")),
    R("commands-stop-fade-negative", lambda t: _cmds(stop=START, stop_fade=-0.5), ValueError,
      ("stop_fade[0, 0]", "-0.5")),
    R("commands-stop-fade-inf", lambda t: _cmds(stop=START, stop_fade=INF), ValueError,
      ("stop_fade[0, 0]", "inf")),
    R("commands-stop-fade-str", lambda t: _cmds(stop=START, stop_fade="slow"), TypeError,
      ("stop_fade", "<U4")),
    R("commands-stop-fade-shape", lambda t: _cmds(stop=START, stop_fade=np.ones(3)), ValueError,
      ("stop_fade", "(3,)")),
    R("commands-reset-shape", lambda t: _cmds(reset=np.ones((N, A), bool)), ValueError, ("reset", "(2, 4)")),
    R("commands-reset-float", lambda t: _cmds(reset=np.ones(N)), TypeError, ("reset", "float64")),
    # --- Crowd.step / Crowd.run -------------------------------------------------------------
    R("step-dt-zero", lambda t: _step(dt=0.0), ValueError, ("dt", "0.0")),
    R("step-dt-negative", lambda t: _step(dt=-1 / 60), ValueError, ("dt", "-0.0166")),
    R("step-dt-nan", lambda t: _step(dt=NAN), ValueError, ("dt", "nan")),
    R("step-dt-inf", lambda t: _step(dt=INF), ValueError, ("dt", "inf")),
    R("step-dt-beyond-float32", lambda t: _step(dt=1e39), ValueError, ("dt", "1e+39", "float32")),
    R("step-dt-str", lambda t: _step(dt="1/60"), TypeError, ("dt", "'1/60'")),
    R("step-rate-zero", lambda t: _step(rate=0.0), ValueError, ("rate[0]", "0.0")),
    R("step-rate-negative", lambda t: _step(rate=np.array([1.0, -2.0])), ValueError, ("rate[1]", "-2.0")),
    R("step-rate-nan", lambda t: _step(rate=np.array([NAN, 1.0])), ValueError, ("rate[0]", "nan")),
    R("step-rate-inf", lambda t: _step(rate=INF), ValueError, ("rate[0]", "inf")),
    R("step-rate-jax-shape", lambda t: _step(rate=jnp.ones(3)), ValueError, ("rate", "(3,)")),
    R("step-rate-shape", lambda t: _step(rate=np.ones(3)), ValueError, ("rate", "(3,)")),
    R("step-rate-beyond-float32", lambda t: _step(rate=1e39), ValueError, ("rate[0]", "1e+39", "float32")),
    R("step-rate-str", lambda t: _step(rate="fast"), TypeError, ("rate", "<U4")),
    R("step-commands-other-crowd", lambda t: CROWD.step(CROWD.init(), cs.Crowd(LIB, 3).commands()), ValueError,
      ("commands", "(3,)")),
    R("step-commands-not-commands", lambda t: CROWD.step(CROWD.init(), {"start": START}), TypeError,
      ("commands", "dict")),
    R("step-state-other-crowd", lambda t: CROWD.step(cs.Crowd(LIB, 3).init(), None), ValueError,
      ("state", "(3, 4)")),
    R("run-dt-zero", lambda t: _run(_frames(), dt=0.0), ValueError, ("dt", "0.0")),
    R("run-rate-negative", lambda t: _run(_frames(), rate=-1.0), ValueError, ("rate[0]", "-1.0")),
    R("run-commands-none", lambda t: _run(None), TypeError, ("commands", "NoneType")),
    R("run-commands-no-frame-axis", lambda t: _run(CROWD.commands()), ValueError, ("commands.reset", "(2,)")),
    # --- warp ---------------------------------------------------------------------------------
    R("warp-tension-1", lambda t: cs.smooth_warp(KNOTS, KNOTS, VALID, 1.0, KNOTS), ValueError, ("tension", "1.0")),
    R("warp-tension-negative", lambda t: cs.warp_tangents(KNOTS, KNOTS, VALID, -0.5), ValueError,
      ("tension", "-0.5")),
    R("warp-tension-nan", lambda t: cs.step_warp(KNOTS, KNOTS, True, True, NAN, 0.5), ValueError,
      ("tension", "nan")),
    R("warp-taus-shape", lambda t: cs.smooth_warp(KNOTS, KNOTS[:, :3], VALID, 0.0, KNOTS), ValueError,
      ("taus", "(1, 3)")),
    R("warp-valid-dtype", lambda t: cs.warp_tangents(KNOTS, KNOTS, KNOTS), TypeError, ("valid", "float64")),
    R("warp-t-scalar", lambda t: cs.smooth_warp(KNOTS, KNOTS, VALID, 0.0, 1.0), ValueError, ("t", "scalar")),
    R("warp-times-nan", lambda t: cs.smooth_warp(np.array([[0.0, NAN, 2.0, 3.0]]), KNOTS, VALID, 0.0, KNOTS),
      ValueError, ("times[0, 1]", "nan")),
    R("warp-times-decreasing", lambda t: cs.smooth_warp(np.array([[0.0, 2.0, 1.0, 3.0]]), KNOTS, VALID, 0.0,
                                                          KNOTS), ValueError, ("times", "2.0", "1.0")),
    R("warp-step-knots", lambda t: cs.step_warp(KNOTS[:, :3], KNOTS[:, :3], True, True, 0.0, 0.5), ValueError,
      ("knot_t", "(1, 3)")),
    # --- BVH -----------------------------------------------------------------------------------
    R("bvh-truncated", lambda t: _bvh(BVH[:BVH.index("MOTION")]), cs.motion.MotionFileError,
      ("bad.bvh", "line", "MOTION")),
    R("bvh-truncated-rows", lambda t: _bvh(BVH.rsplit("\n", 2)[0] + "\n"), cs.motion.MotionFileError,
      ("bad.bvh", "line", "2")),
    R("bvh-number-garbage", lambda t: _bvh(BVH.replace("0 17 1 0", "0 17 x1 0")), cs.motion.MotionFileError,
      ("bad.bvh", "line 20", "'x1'")),
    R("bvh-nan-value", lambda t: _bvh(BVH.replace("0 17 1 0", "0 nan 1 0")), cs.motion.MotionFileError,
      ("bad.bvh", "line 20", "'nan'")),
    R("bvh-huge-value", lambda t: _bvh(BVH.replace("0 17 1 0", "0 1e300 1 0")), cs.motion.MotionFileError,
      ("bad.bvh", "line 20", "'1e300'")),
    R("bvh-offset-count", lambda t: _bvh(BVH.replace("OFFSET 1 -1 0", "OFFSET 1 -1")), cs.motion.MotionFileError,
      ("bad.bvh", "line 8", "OFFSET")),
    R("bvh-unknown-channel", lambda t: _bvh(BVH.replace("Zrotation Xrotation Yrotation\n    End",
                                                         "Zrotation Wrotation Yrotation\n    End")),
      cs.motion.MotionFileError, ("bad.bvh", "line 9", "'Wrotation'")),
    R("bvh-missing-brace", lambda t: _bvh(BVH.replace("  JOINT LeftUpLeg\n  {", "  JOINT LeftUpLeg")),
      cs.motion.MotionFileError, ("bad.bvh", "line", "'{'")),
    R("bvh-frame-time-zero", lambda t: _bvh(BVH.replace("Frame Time: 0.0083333", "Frame Time: 0")),
      cs.motion.MotionFileError, ("bad.bvh", "line 18", "Frame Time")),
    R("bvh-frames-garbage", lambda t: _bvh(BVH.replace("Frames: 2", "Frames: two")), cs.motion.MotionFileError,
      ("bad.bvh", "line 17", "'two'")),
    R("bvh-empty", lambda t: _bvh(""), cs.motion.MotionFileError, ("bad.bvh", "line 1", "HIERARCHY")),
    R("bvh-scale-zero", lambda t: cs.motion.parse_bvh(BVH, scale=0.0), ValueError, ("scale", "0.0")),
    R("bvh-drop-tpose", lambda t: cs.motion.parse_bvh(BVH, drop_tpose="yes"), ValueError, ("drop_tpose", "'yes'")),
    R("bvh-file-garbage", lambda t: (t / "x.bvh").write_bytes(bytes(range(256)) * 4) and cs.motion.read_bvh(t / "x.bvh"),
      cs.motion.MotionFileError, ("x.bvh", "line 1")),
    R("bvh-text-not-str", lambda t: cs.motion.parse_bvh(None), TypeError, ("text", "NoneType")),
    # --- ASF/AMC ---------------------------------------------------------------------------------
    R("asf-length-nan", lambda t: _asf_amc(t, asf=ASF.replace("length 7", "length nan")), cs.motion.MotionFileError,
      ("t.asf", "line 19", "'nan'")),
    R("asf-unknown-dof", lambda t: _asf_amc(t, asf=ASF.replace("dof rx ry rz", "dof rx ry qq")),
      cs.motion.MotionFileError, ("t.asf", "line 21", "'qq'")),
    R("asf-direction-count", lambda t: _asf_amc(t, asf=ASF.replace("direction 0 -1 0", "direction 0 -1")),
      cs.motion.MotionFileError, ("t.asf", "line 18", "direction")),
    R("asf-truncated", lambda t: _asf_amc(t, asf=ASF[:ASF.index(":hierarchy")]), cs.motion.MotionFileError,
      ("t.asf", "line", "hierarchy")),
    R("amc-garbage-value", lambda t: _asf_amc(t, amc=AMC.replace("lfemur 20 0 0", "lfemur 20 abc 0")),
      cs.motion.MotionFileError, ("t_01.amc", "line 8", "'abc'")),
    R("amc-inf-value", lambda t: _asf_amc(t, amc=AMC.replace("lfemur 20 0 0", "lfemur 20 inf 0")),
      cs.motion.MotionFileError, ("t_01.amc", "line 8", "'inf'")),
    R("amc-value-count", lambda t: _asf_amc(t, amc=AMC.replace("lfemur 20 0 0", "lfemur 20 0")),
      cs.motion.MotionFileError, ("t_01.amc", "line 8", "'lfemur'", "2 values")),
    R("amc-frame-number", lambda t: _asf_amc(t, amc=AMC.replace("\n2\n", "\n3\n")), cs.motion.MotionFileError,
      ("t_01.amc", "line 6", "3")),
    R("amc-unknown-bone", lambda t: _asf_amc(t, amc=AMC.replace("lfemur 20", "rfemur 20")), cs.motion.MotionFileError,
      ("t_01.amc", "line 8", "'rfemur'")),
    R("amc-empty", lambda t: _asf_amc(t, amc=""), cs.motion.MotionFileError, ("t_01.amc", "line 1", "no frames")),
    R("amc-fps-zero", lambda t: _asf_amc(t, fps=0), ValueError, ("fps", "0")),
]


def _params(rows):
    out = []
    for r in rows:
        marks = () if r.mark is None else (r.mark,)
        out.append(pytest.param(r, id=r.id, marks=marks))
    return out


def test_the_table_is_large_and_ids_unique():
    ids = [r.id for r in ROWS]
    assert len(ids) == len(set(ids))
    assert len(ROWS) >= 40
    assert sum(r.mark is None for r in ROWS) >= 40


@pytest.mark.parametrize("row", _params(ROWS))
def test_bad_input_names_field_and_value(row: Row, tmp_path):
    with pytest.raises(Exception) as info:
        row.call(tmp_path)
    err = info.value
    # The exact type: a MotionFileError is a ValueError, but a row that expects a
    # ValueError must not be satisfied by a reader error, nor by some other subclass.
    assert type(err) is row.error, f"{type(err).__name__}: {err}"
    msg = str(err)
    for s in row.says:
        assert s in msg, f"{s!r} not in {msg!r}"


def test_valid_inputs_pass():
    """The table's good counterparts are accepted (the checks are not over-eager)."""
    clip = cs.make_clip("c", ["RS", "DS", "LS", "DS"], [0.4, 0.1, 0.4, 0.1], cyclic=True, tau0=0.5, fps=30)
    assert clip.phases.dtype == np.int8 and clip.durations.dtype == np.float64
    assert cs.make_clip("stand", ["DS"], [1.0], cyclic=True).length == 1
    lib = cs.ClipLibrary([WALK], capacity=2).add(clip)
    assert lib.index("c") == 1 and lib.index(np.int64(0)) == 0
    cmds = _cmds(start=START, clip="walk", priority=np.float32(2.0), fade_in=0, entry="best",
                 stop=~START, stop_fade=np.array([NAN, 0.0, 0.3, 1]), reset=np.array([False, True]))
    assert np.asarray(cmds.stop_fade)[0, 0] < 0 and np.asarray(cmds.stop_fade)[0, 1] == 0.0
    assert cs.motion.parse_bvh(BVH).positions.shape == (2, 3, 3)


def test_validate_helpers():
    """The host checks in ``crowdsync._engine.validate`` that ``Crowd.step``/``run``/``commands`` call."""
    from crowdsync._engine import validate as V

    np.testing.assert_array_equal(V.check_rate(1.5, 3), [1.5, 1.5, 1.5])
    with pytest.raises(ValueError, match=r"rate\[1\]: .*0\.0"):
        V.check_rate([1.0, 0.0], 2)
    with pytest.raises(TypeError, match="rate"):
        V.check_rate("fast", 2)
    with pytest.raises(ValueError, match=r"rate: shape \(3,\)"):
        V.check_rate(np.ones(3), 2)
    np.testing.assert_array_equal(V.check_stop_fade([NAN, 0.5], (2, 2)), [[-1.0, 0.5], [-1.0, 0.5]])
    np.testing.assert_array_equal(V.check_stop_fade(None, (1, 2)), [[-1.0, -1.0]])
    with pytest.raises(ValueError, match=r"stop_fade\[0, 1\]: .*-2"):
        V.check_stop_fade([0.0, -2.0], (1, 2))
    cmds = _cmds()
    assert V.check_commands(cmds, N, A) is None
    assert V.check_commands(_frames(3), N, A, frames=True) == 3
    with pytest.raises(ValueError, match=r"commands\.reset: shape \(2,\) must be \(3,\)"):
        V.check_commands(cmds, 3, A)
    with pytest.raises(TypeError, match="commands: .*dict"):
        V.check_commands({}, N, A)
    V.check_state(CROWD.init(), N, A)
    with pytest.raises(ValueError, match=r"state: \(characters, slots\) = \(2, 4\), this crowd's are \(5, 4\)"):
        V.check_state(CROWD.init(), 5, A)
    # A CharState (record=True) is checked by its fields.
    with pytest.raises(ValueError, match=r"state\.status: shape \(2, 4\)"):
        V.check_state(CROWD.init(record=True), 5, A)


# --- the command line -----------------------------------------------------------------------

CLI_USAGE = [
    (["demo", "--crowd", "0"], "--crowd", "0"),
    (["demo", "--seconds", "-1"], "--seconds", "-1"),
    (["demo", "--fps", "nan"], "--fps", "nan"),
    (["demo", "--seconds", "inf"], "--seconds", "inf"),
    (["demo", "--seed", "1.5"], "--seed", "1.5"),
    (["demo", "--preview", "-1"], "--preview", "-1"),
    (["bench", "--sizes", "0"], "--sizes", "0"),
    (["bench", "--frames", "many"], "--frames", "many"),
    (["bench", "--methods", "loop"], "--methods", "loop"),
    (["phases", "x.bvh", "--min-duration", "0"], "--min-duration", "0"),
]


@pytest.mark.parametrize("argv,option,value", CLI_USAGE, ids=[" ".join(a) for a, _, _ in CLI_USAGE])
def test_cli_rejects_bad_options(argv, option, value, capsys):
    with pytest.raises(SystemExit) as info:
        cli_main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err and value in err, err
    assert "Traceback" not in err


def test_cli_reports_bad_files_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text(BVH.replace("0 17 1 0", "0 17 x1 0"))
    cases = [([str(tmp_path / "missing.bvh")], ("missing.bvh", "no such file")),
             ([str(bad)], ("bad.bvh", "line 20", "'x1'")),
             ([str(tmp_path / "notes.txt")], ("notes.txt", "'.txt'"))]
    (tmp_path / "notes.txt").write_text("hello")
    for files, says in cases:
        assert cli_main(["phases", *files]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, err
        for s in says:
            assert s in err, (s, err)


def markdown_table() -> str:
    """The README table (bad input | error), from the rows' actual messages."""
    import tempfile

    lines = ["| bad input | error |", "|---|---|"]
    with tempfile.TemporaryDirectory() as d:
        for r in ROWS:
            try:
                r.call(pathlib.Path(d))
                got = "(no error)"
            except Exception as e:  # noqa: BLE001 - reported as is
                got = f"`{type(e).__name__}`: {str(e).splitlines()[0]}"
            got = got.replace("|", "\\|")
            if len(got) > 150:
                got = got[:147] + "..."
            tag = " *(xfail: needs a fix)*" if r.mark is not None else ""
            lines.append(f"| {r.id}{tag} | {got} |")
    return "\n".join(lines)


if __name__ == "__main__":  # python tests/test_validation.py prints the README table
    print(markdown_table())

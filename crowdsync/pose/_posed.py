"""The posed crowd in one call a frame: the crowd step, the pose stage and the support constraints.

:class:`PosedCrowd` runs what a game loop runs every frame, :meth:`crowdsync.Crowd.step`,
:func:`~crowdsync.pose.pose_frame` and :func:`~crowdsync.pose.apply_support_constraints`
on the frame's support, as one jitted XLA program: on the CPU two compiled custom calls
(``crowdsync/_engine/fast``), the crowd's frame, then the pose and the constraints in one
(``cs_posed``: each block of characters posed, then constrained, while its positions are in
the cache; the first frame, which starts the constraint state from its pose, and
``contacts`` other than ``"none"``, whose support is chosen in JAX from the pose, take the
two calls), with nothing between them but the buffers they pass on, so a frame pays one
dispatch and no eager JAX operation (the three calls pay three, and their glue). The results are the three calls' (the same jitted stages traced
into one program: ``tests/test_posed.py`` holds them to each other), on either backend;
the crowd state is donated as :meth:`crowdsync.Crowd.step` donates it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import numpy as np

from .._engine import crowd as _crowd
from .._engine import fast as _fast
from .._engine import state as S
from .._engine.crowd import Crowd
from . import _constraints as K
from . import _rigpose as R


class PosedState(NamedTuple):
    """A posed crowd's state: the crowd's, the pose stage's and the constraint stage's.

    Attributes:
      crowd: the :class:`crowdsync.CrowdState` (:meth:`crowdsync.Crowd.init`).
      pose: the :class:`~crowdsync.pose.PoseState` (:func:`~crowdsync.pose.init_pose_state`).
      constraints: the :class:`~crowdsync.pose.ConstraintState`, or None before the first
        frame (which starts it from its own pose, as :func:`~crowdsync.pose.init_constraints`).
    """

    crowd: S.CrowdState
    pose: R.PoseState
    constraints: K.ConstraintState | None


class PosedFrame(NamedTuple):
    """What a posed frame gives.

    Attributes:
      frame: the crowd's :class:`crowdsync.Frame`.
      pose: the :class:`~crowdsync.pose.RigPose` (the blended pose, before the constraints).
      positions: ``float32[N, J, 3]`` the constrained joint positions, world metres.
      report: the constraint stage's :class:`~crowdsync.pose.ConstraintReport`.
    """

    frame: S.Frame
    pose: R.RigPose
    positions: jax.Array
    report: K.ConstraintReport


@functools.partial(jax.jit, donate_argnums=(3,),
                   static_argnames=("fast", "buffer", "chunk", "legs", "contacts", "refine", "pose_compiled",
                                    "constraints_compiled"))
def _posed_step(lib, prm, clip_tau0, cstate, cmds, dt, rate, rig, pstate, kstate, kprm, scale, *, fast, buffer,
                chunk, legs, contacts, refine, pose_compiled, constraints_compiled):
    """One posed frame: :func:`crowdsync._engine.crowd._frame`, :func:`R._pose_frame_traced`
    and :func:`K._crowd_step_traced` (what the three jitted calls run), in one program."""
    cstate, fr = _crowd._frame(lib, prm, clip_tau0, cstate, cmds, dt, rate, False, buffer, chunk, fast)
    if pose_compiled and constraints_compiled and contacts == "none" and kstate is not None:
        # Both compiled stages in one custom call (fast.posed): the same arithmetic.
        args, given = R._pose_frame_inputs(rig, fr.clip, fr.motion_time, fr.weight, fr.neutral, fr.neutral_time,
                                           fr.rate, dt, scale, None, None)
        sup, kdt, ksc = K._crowd_step_inputs(fr.clip.shape[0], fr.support, dt,
                                             rig.leg_length if scale is None else scale)
        cons = K._compiled_inputs(None, sup, legs, kprm, kdt, ksc)
        res = _fast.posed(*R._compiled_args(rig, pstate, *args), kstate._asdict(), cons, refine=refine, given=given)
        clip, tau, _, _, neutral_time = args[:5]
        pstate, pose = R._compiled_result(res, pstate, clip, tau, neutral_time, args[8], args[9], given)
        kstate, pos, report = K._compiled_result(res, sup)
        return PosedState(cstate, pstate, kstate), PosedFrame(fr, pose, pos, report)
    pstate, pose = R._pose_frame_traced(rig, pstate, fr.clip, fr.motion_time, fr.weight, fr.neutral, fr.neutral_time,
                                        fr.rate, dt, scale, None, None, slerp=False, refine=refine,
                                        compiled=pose_compiled)
    if kstate is None:
        kstate = K.init_constraints(pose.positions, legs)
    kstate, pos, report = K._crowd_step_traced(kstate, pose.positions, fr.support, legs, kprm, dt,
                                               rig.leg_length if scale is None else scale, contacts,
                                               compiled=constraints_compiled)
    return PosedState(cstate, pstate, kstate), PosedFrame(fr, pose, pos, report)


class PosedCrowd:
    """A :class:`crowdsync.Crowd` posed on a rig and held to its support, one jitted call a frame.

    :meth:`step` is :meth:`crowdsync.Crowd.step`, then :func:`~crowdsync.pose.pose_frame` of its
    frame (``slerp=False``), then :func:`~crowdsync.pose.apply_support_constraints` of that
    pose on the frame's ``support``, fused into one XLA program (module docstring): the same
    results, one dispatch (``benchmarks/crowd_budget.py`` times both: at 1 000 characters
    1.85 against 2.01 ms of CPU a frame, medians of three runs at load 3.2-3.8; what a call
    costs by itself is mostly JAX's per-buffer cost, which the one call does not lower).

    Args:
      crowd: the :class:`crowdsync.Crowd` (its backend and configuration are used as they are;
        recording states are not posed here).
      rig: the :class:`~crowdsync.pose.RigLibrary` of the crowd's library
        (:func:`~crowdsync.pose.make_rig_library`).
      legs: :func:`~crowdsync.pose.make_leg_joints` of the rig's skeleton (default: from its
        feet, parents and root).
      scale: ``float32[N]`` or a float: each character's leg length in metres, for the pose
        and the constraints (default the rig skeleton's).
      params: :class:`~crowdsync.pose.ConstraintParams` (default: its defaults).
      contacts: as :func:`~crowdsync.pose.apply_support_constraints`' (``"none"``, ``"flight"``,
        ``"union"``).
      refine: the pose blend's power steps (as :func:`~crowdsync.pose.pose_frame`'s).
      backend: the pose and constraint stages' (as theirs: ``"auto"``, ``"xla"``, ``"cpu"``).

    Example::

        posed = PosedCrowd(crowd, rig)
        state = posed.init()
        state, out = posed.step(state, cmds, dt=1 / 60)   # out.positions: float32[N, J, 3]
    """

    def __init__(self, crowd: Crowd, rig: R.RigLibrary, *, legs: K.LegJoints | None = None, scale=None,
                 params: K.ConstraintParams | None = None, contacts: str = "none", refine: int = 1,
                 backend: str = "auto"):
        if not isinstance(crowd, Crowd):
            raise TypeError(f"crowd: expected a crowdsync.Crowd, got {type(crowd).__name__}")
        if not isinstance(rig, R.RigLibrary):
            raise TypeError(f"rig: expected a RigLibrary (make_rig_library), got {type(rig).__name__}")
        if rig.num_frames.shape[0] < crowd.library.capacity:
            raise ValueError(f"rig: {rig.num_frames.shape[0]} clip rows, the crowd's library holds "
                             f"{crowd.library.capacity} (make_rig_library of the crowd's library)")
        if legs is None:
            legs = K.make_leg_joints(rig.feet, rig.parents, rig.root)
        if not isinstance(legs, K.LegJoints):
            raise TypeError(f"legs: expected a LegJoints (make_leg_joints), got {type(legs).__name__}")
        if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) or refine < 0:
            raise ValueError(f"refine: expected an integer >= 0, got {refine!r}")
        n = crowd.num_characters
        if scale is not None:
            scale = np.asarray(scale, np.float32)
            if scale.shape not in ((), (n,)):
                raise ValueError(f"scale: shape {scale.shape} must be () or ({n},)")
            bad = scale[~(np.isfinite(scale) & (scale > 0))]
            if bad.size:
                raise ValueError(f"scale: leg lengths must be finite and > 0, got {float(bad[0])!r}")
            scale = jax.device_put(scale)
        self.crowd, self.rig, self.legs, self.scale = crowd, rig, legs, scale
        self.params = K.ConstraintParams() if params is None else params
        if not isinstance(self.params, K.ConstraintParams):
            raise TypeError(f"params: expected a ConstraintParams, got {type(self.params).__name__}")
        self._kprm = K._frame_params(self.params)  # its fields as float32 device scalars, once
        self.contacts = K._check_mode(contacts)
        self.refine = int(refine)
        # Which stages run compiled (an error here for backend="cpu" where one cannot).
        self._pose_compiled = R._compiled_for(backend, rig, crowd.config.slots, False)
        self._constraints_compiled = K._compiled_for(backend, legs, rig.num_joints)
        self.backend = backend

    def init(self, *, root_xz=None, heading=None, alive=True) -> PosedState:
        """The state before the first frame: :meth:`crowdsync.Crowd.init` (``alive`` as its),
        :func:`~crowdsync.pose.init_pose_state` (``root_xz``, ``heading`` as its) and no
        constraint state yet (the first :meth:`step` starts it from its pose)."""
        return PosedState(self.crowd.init(alive=alive),
                          R.init_pose_state(self.crowd.config.slots, self.crowd.num_characters, root_xz=root_xz,
                                            heading=heading), None)

    def step(self, state: PosedState, commands=None, dt: float = 1 / 60, rate=None) -> tuple[PosedState, PosedFrame]:
        """One posed frame (class docstring): ``Crowd.step``, ``pose_frame``, ``apply_support_constraints``.

        Args:
          state: from :meth:`init` or the previous call (its crowd state's buffers are
            donated, as :meth:`crowdsync.Crowd.step` donates them: do not use it after the call).
          commands, dt, rate: as :meth:`crowdsync.Crowd.step`'s.

        Returns:
          ``(state, PosedFrame)``.
        """
        if not isinstance(state, PosedState):
            raise TypeError(f"state: expected a PosedState (PosedCrowd.init), got {type(state).__name__}")
        if state.pose.clip.shape != (self.crowd.num_characters, self.crowd.config.slots):
            raise ValueError(f"state.pose.clip: expected shape {(self.crowd.num_characters, self.crowd.config.slots)}"
                             f" (characters, slots), got {state.pose.clip.shape}")
        args, fast = self.crowd._step_args(state.crowd, commands, dt, rate)
        return _posed_step(*args, self.rig, state.pose, state.constraints, self._kprm, self.scale,
                           fast=fast, buffer=self.crowd.buffer, chunk=self.crowd.chunk, legs=self.legs,
                           contacts=self.contacts, refine=self.refine, pose_compiled=self._pose_compiled,
                           constraints_compiled=self._constraints_compiled)

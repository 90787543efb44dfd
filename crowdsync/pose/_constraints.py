"""Support constraints after blending: planted feet stay put, the root follows the support.

Blending two motions that both plant the right foot still slides it: each clip holds the
foot at its own place relative to the root, and the changing weights drag the blended foot
from one place to the other. The synchronization makes the clips agree on *which* foot is
planted (a sequence of unique constraints); this stage, run on the blended pose's world
joint positions, makes the foot stay where it landed. It works frame by frame (a crowd
cannot look ahead) and needs nothing but the positions and, per frame, which feet the
support plants:

* **Locks.** When a foot lands (the support starts planting it: the landing that
  ``Frame.footsteps`` reports), its current position becomes its lock: the ankle's ground
  position, the toe's, and the foot's heading.
  While the support plants it (``Frame.support``: ``DS`` both, ``LS`` left, ``RS`` right,
  ``FL`` none), the foot is carried rigidly (every distance inside it kept) so that its
  *pivot* stays on the lock in the ground plane and its heading stays the locked one; its
  height and pitch stay the blended pose's, so a heel that lands high settles and a heel
  that lifts rolls the foot. After the support lifts it, the lock still holds until the
  blended foot has risen ``lift_height`` above its lowest point of the plant (a foot the
  support lifts while the blend keeps it down, as when a stand takes over, stays put). The pivot is the ankle until the blended heel rises
  ``heel_rise`` above its lowest point since the landing; from then on the toe is (heel
  off: the foot turns about the ball). The lock's weight eases in over ``ease_in`` seconds
  at the landing and out over ``ease_out`` at the lift (a smoothstep), so the foot joins
  its blended motion again without a jump; how far it had to travel is reported (the
  release gap), so a lock that pins a foot far from the pose and lets go cannot hide it.
* **The slack.** The gap between a held foot and the blended one is what its release
  gives back; ``slack`` bounds what the stage itself adds to it (the root's held return,
  below). Past the slack (the clips plant the foot at different places, a double support
  whose stance the blend changes) the held foot may follow the blend by the excess, at
  most ``follow_speed`` (0 by default), while the other foot anchors the root and carries
  the weight: a slow, measured slide (the locked toe's slide) instead of a gap the release
  would give back all at once.
* **The root follows the support.** While a foot stays planted, the whole body is moved
  (horizontally) by the opposite of that foot's blended slide, so the planted foot stays
  on its lock with the leg exactly as blended (a support-anchored root). In double support
  the body follows the mean slide of both feet (it stays between them, where both legs
  reach best) and the two-bone leg IK (:mod:`crowdsync.pose._ik`: knee direction from
  the blended pose, small stretch allowed) holds each foot on its lock. The reach is
  clamped: a lock the leg cannot reach is dragged to where the ankle got, so the foot
  slides as little as the leg needs (and the slide is measured) instead of being left
  behind. The offset from the intended (blended) root trajectory is the
  root drift; while no foot anchors (flight, or nothing planted) it decays back to zero
  with the time constant ``restore_time`` (at most ``restore_speed``), and slowly while a
  foot anchors (at most ``restore_speed_held``: the planted legs' IK takes up the
  difference, fading out as their gap nears the slack, so the return does not build the
  gaps it would give back at the release), so that a long walk does not wander off; it
  never exceeds ``max_drift`` leg lengths nor ``root_tolerance`` metres (5 cm by default:
  a character that follows a simulator's track stays on it).
* **The hips and the knees.** With the root bound, a locked leg is often asked to reach
  farther than the blend's: ``hip_drop`` lowers the body (all but the locked feet) while a
  locked ankle is farther from its hip than ``hip_reach`` of the leg's length, at most
  ``hip_speed`` per second, so the leg keeps a bend (Houdini's crowd solver "adjusts the
  hips", UE5's foot placement adjusts the pelvis); ``knee_soft`` damps the reach near full
  extension (the knee straightens gradually, the ankle stopping that much short).
* **A driver without synchronization.** An engine that does not synchronize support
  phases has no support to trust; it can only detect contacts on the blended pose.
  :func:`contact_support` applies the project's contact rule causally (the lowest foot
  joint within ``contact_height`` of the floor and slower than ``contact_speed``, by a
  backward difference) and gives the support that drives the same stage:
  the baseline that synchronized blends must beat. Where such contacts join a support
  (``contacts="union"``), a foot whose lock is still easing out is not planted again by
  them (the rule's height band is wide: a foot just let go would be locked again wherever
  the ease has it, carrying its gap into a new plant).

Lengths are relative to the character's leg length ``scale`` (metres), like the contact
rule's. One character per call, or a leading ``N`` axis for a crowd. The per-frame crowd
stage is the one implementation: :func:`constrain_crowd` scans it over a whole crowd's
frames at once (offline, e.g. for export), :func:`constrain_clip` over one character's.

**The compiled CPU stage.** On the CPU (``backend="auto"``, where the crowd's compiled frame
is built) the per-character step (:func:`_step`, for the support each character follows) runs
as one C++ custom call over the whole crowd (``crowdsync/_engine/fast/constraints.cc``,
split over XLA's threads); the support itself (the contacts detected on the pose, where
``contacts`` or ``union`` ask for them) is still chosen in JAX. Online and offline (and one
character, a crowd of one) take the same kernel, so they stay identical to each other. It
agrees with the JAX step to float32 rounding (``tests/test_constraints_kernel.py`` states
the tolerances); derivatives through it are the JAX step's (its JVP, recomputed).
``backend="xla"`` (accelerators), ``CROWDSYNC_FAST=0`` and legs it cannot hold
(:func:`crowdsync._engine.fast.constraints_supports`) run the JAX step, which stays the
reference.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._engine import fast as _fast
from .._engine.algebra import Phase
from ..motion import FootJoints
from ._ik import DEFAULT_MAX_STRETCH, turn_foot, two_bone_ik, yaw_of
from ._positions import wrap_angle
from ._rigpose import host_array, host_scalar  # the host-side argument casts the pose stage uses too

# --- configuration --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class LegJoints:
    """Static joint indices of the legs (hashable: a jit static argument).

    Attributes:
      root: the root joint.
      hip, knee, ankle, toe: ``(left, right)`` joints (the toe is the ankle where a foot has
        no toe).
      foot: per side, the joints the ankle carries rigidly (the ankle first, then the toe,
        then its other descendants), both sides padded to one length by repeating the last.
    """

    root: int
    hip: tuple[int, int]
    knee: tuple[int, int]
    ankle: tuple[int, int]
    toe: tuple[int, int]
    foot: tuple[tuple[int, ...], tuple[int, ...]]


def make_leg_joints(feet: FootJoints, parents: Sequence[int] | None = None, root: int = 0) -> LegJoints:
    """The :class:`LegJoints` of a skeleton (host-side).

    Args:
      feet: the skeleton's :class:`~crowdsync.motion.FootJoints` (hip, knee and ankle required).
      parents: parent of each joint (-1 for the root); with it, every descendant of an
        ankle moves with its foot. Without it, only the ankle and toe do.
      root: the root joint.

    Raises:
      ValueError: a missing hip, knee or ankle, or a toe that is not below its ankle.
    """
    if not isinstance(feet, FootJoints):
        raise TypeError(f"feet: expected a crowdsync.motion.FootJoints, got {type(feet).__name__}")
    sides = []
    for side in ("left", "right"):
        hip, knee, ankle, toe = (getattr(feet, f"{side}_{p}") for p in ("hip", "knee", "ankle", "toe"))
        for nm, j in (("hip", hip), ("knee", knee), ("ankle", ankle)):
            if j < 0:
                raise ValueError(f"feet.{side}_{nm}: the leg IK needs this joint, got {j}")
        toe = ankle if toe < 0 else toe
        foot = [ankle] + ([toe] if toe != ankle else [])
        if parents is not None:
            par = [int(p) for p in parents]
            below = [j for j in range(len(par)) if j not in foot and _descends(par, j, ankle)]
            if toe != ankle and not _descends(par, toe, ankle):
                raise ValueError(f"feet.{side}_toe: joint {toe} is not below the ankle {ankle}")
            foot += below
        sides.append((hip, knee, ankle, toe, foot))
    n = max(len(s[4]) for s in sides)
    pad = [tuple(s[4] + [s[4][-1]] * (n - len(s[4]))) for s in sides]
    return LegJoints(root=int(root), hip=(sides[0][0], sides[1][0]), knee=(sides[0][1], sides[1][1]),
                     ankle=(sides[0][2], sides[1][2]), toe=(sides[0][3], sides[1][3]),
                     foot=(pad[0], pad[1]))


def _descends(parents, j, ancestor):
    while j >= 0:
        j = parents[j]
        if j == ancestor:
            return True
    return False


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ConstraintParams:
    """Parameters of the constraint stage (all traced: new values compile nothing).

    Attributes:
      ease_in: seconds over which a lock takes hold after a landing.
      ease_out: seconds over which it lets go after a lift.
      max_stretch: largest lengthening of the leg bones by the IK (fraction).
      heel_rise: heel lift (leg lengths above its lowest point in the plant) at which the
        foot's pivot moves from the ankle to the toe.
      lift_height: how far (leg lengths) the blended foot must rise above its lowest point in
        the plant before a lock the support no longer asks for lets go.
      restore_time: time constant (s) of the root's return to its intended trajectory while
        no foot anchors it.
      restore_speed: fastest return while no foot anchors the root, leg lengths per second.
      restore_speed_held: fastest return while one does (its leg's IK absorbs it).
      max_drift: largest distance of the root from its intended trajectory, leg lengths.
      root_tolerance: largest distance of the root from its intended trajectory in
        **metres** (the smaller of this and ``max_drift`` holds): 5 cm by default, so a
        character that must follow a simulator's track stays on it and the legs' IK takes
        up the rest; ``float("inf")`` leaves only ``max_drift``.
      slack: a gap (leg lengths, ground plane) between a held foot and the blended one:
        the root's return to its trajectory while feet anchor fades out as an anchored
        foot's gap nears it (so the stage does not build gaps past it), and past it a held
        foot follows the blend by the excess at up to ``follow_speed``.
      follow_speed: fastest a held foot whose gap exceeds ``slack`` follows the blended one
        (by the excess only), leg lengths per second, while the other foot is anchored and
        carries the weight: the release gap shrinks by a slide this slow, and every plant
        that stays within the slack stays exactly put (0, the default: never; a locked
        foot moves only where its leg cannot reach).
      hip_drop: largest lowering of the pelvis (the whole body but the locked feet), leg
        lengths, so that locked legs do not overstretch: while a lock pulls an ankle
        farther from its hip than ``hip_reach`` of the leg's length, the body goes down
        until it is not (at most ``hip_speed`` leg lengths per second either way); a free
        leg keeps its blended foot and bends its knee; 0: off. On by default (0.1): with the
        root bound, it halves the locked legs' misses and takes straight knees from about a
        quarter of the leg-frames to a tenth (benchmarks/constraints.py ``--quality``).
      hip_reach: the share of a leg's length (thigh + shin) a locked leg may reach before
        the pelvis is lowered.
      hip_speed: fastest change of the pelvis lowering, leg lengths per second.
      knee_soft: softens the reach near a straight knee (the "soft IK" damping): a target
        within ``knee_soft`` of a leg's length from full extension is approached
        exponentially, so the knee straightens gradually instead of snapping; the ankle
        then stops short by what is softened (reported as ``miss``, and a lock the leg
        does not reach is dragged along). 0: off; 0.02 by default (straight knees from
        about a tenth of the leg-frames to almost none, with the hips adjusted).
      knee_straight: a knee whose offset from its hip-target axis is below this share of the
        thigh is nearly straight and bends only forwards (towards its foot) when the IK folds
        the leg: the part of its offset that points backwards is dropped (fading out up to
        twice the share; :func:`two_bone_ik`'s ``straight``). 0: off; 0.15 by default (a
        knee within about 17 degrees of straight, thigh and shin alike).
      settle_height: a foot the support plants while its lowest joint (ankle or toe) is more
        than this many leg lengths above ``floor`` is not locked yet: the lock takes the
        blended foot as it is, anchors nothing, and locks where the foot comes down. A
        support's phases begin before the heel strikes (the captures' contacts are detected
        with a margin), and a lock taken there held the foot in the air and pulled the
        root after it. 0: off (lock at the support's landing); 0.05 by default (about
        4.5 cm on a 0.9 m leg). It assumes the flat floor at ``floor``.
      contact_height: :func:`contact_support`'s height threshold, leg lengths above ``floor``.
      contact_speed: its speed threshold, leg lengths per second.
      floor: the floor height in metres.
    """

    ease_in: float = 0.03
    ease_out: float = 0.2
    max_stretch: float = DEFAULT_MAX_STRETCH
    heel_rise: float = 0.03
    lift_height: float = 0.03
    restore_time: float = 0.4
    restore_speed: float = 0.5
    restore_speed_held: float = 0.05
    max_drift: float = 0.5
    root_tolerance: float = 0.05
    slack: float = 0.05
    follow_speed: float = 0.0
    hip_drop: float = 0.1
    hip_reach: float = 0.97
    hip_speed: float = 0.5
    knee_soft: float = 0.02
    knee_straight: float = 0.15
    settle_height: float = 0.05
    contact_height: float = 0.2
    contact_speed: float = 1.3
    floor: float = 0.0


class ConstraintState(NamedTuple):
    """One character's constraint state (a crowd adds a leading ``N`` axis to every field).

    Feet are ordered (left, right); ``xz`` are ground-plane world coordinates in metres.
    """

    offset: jax.Array  # float32[3] root offset from the intended trajectory (y stays 0)
    weight: jax.Array  # float32[2] lock ease progress in [0, 1] (before the smoothstep)
    planted: jax.Array  # bool[2] the lock held the foot last frame
    held: jax.Array  # float32[2, 2, 2] (ankle, toe) ground positions (xz) of the fully locked foot
    lock_yaw: jax.Array  # float32[2] the foot's locked heading (radians about +Y)
    roll: jax.Array  # float32[2] the foot's pivot, 0 at the ankle to 1 at the toe (heel off)
    heel_min: jax.Array  # float32[2] lowest blended ankle height since the landing (m)
    low_min: jax.Array  # float32[2] lowest blended foot height (ankle or toe) since the landing (m)
    prev_feet: jax.Array  # float32[2, 2, 3] last frame's blended ankle and toe (world)
    drop: jax.Array  # float32[] how far the pelvis is lowered (m, >= 0)


class ConstraintReport(NamedTuple):
    """What the stage did on one frame (leading axes as the positions').

    Attributes:
      weight: ``float32[2]`` the lock weights applied (after the smoothstep).
      planted: ``bool[2]`` the support planted the foot.
      holding: ``bool[2]`` the lock held it (the support planted it, or lifted it while the
        blended foot had not left the floor yet).
      roll: ``float32[2]`` the pivot (0 ankle, 1 toe).
      target: ``float32[2, 3]`` the ankle target given to the IK.
      miss: ``float32[2]`` distance the IK ankle stopped short of its target (m; 0 where
        the leg is not constrained).
      stretch: ``float32[2]`` factor the leg bones were lengthened by (1: none).
      released: ``bool[2]`` the lock let go this frame.
      release_gap: ``float32[2]`` at a release, the largest distance (ankle or toe, m)
        between the constrained foot and the blended one (at the moved root): what the
        ease-out has to absorb. 0 elsewhere.
      offset: ``float32[3]`` the root's offset from its intended trajectory (m).
      support: ``int8[]`` the support that drove the frame.
      drop: ``float32[]`` how far the pelvis was lowered (m).
    """

    weight: jax.Array
    planted: jax.Array
    holding: jax.Array
    roll: jax.Array
    target: jax.Array
    miss: jax.Array
    stretch: jax.Array
    released: jax.Array
    release_gap: jax.Array
    offset: jax.Array
    support: jax.Array
    drop: jax.Array


# --- the stage ------------------------------------------------------------------------------

def _rows(p, idx):
    """``p[idx]`` for static nested index tuples, by slices (under ``vmap`` a constant-index
    gather costs far more on the CPU than slices and a concatenation)."""
    if isinstance(idx, int):
        return p[idx]
    return jnp.stack([_rows(p, i) for i in idx])


def _feet_of(p, legs: LegJoints):
    """``float32[2, 2, 3]``: (left, right) x (ankle, toe) of positions ``float32[J, 3]``."""
    return _rows(p, ((legs.ankle[0], legs.toe[0]), (legs.ankle[1], legs.toe[1])))


def init_constraints(positions, legs: LegJoints) -> ConstraintState:
    """The state before the first frame: nothing locked, the root on its trajectory.

    Args:
      positions: ``float32[J, 3]`` (or ``[N, J, 3]``) the first frame's blended pose, world
        metres (its feet are the contact rule's "previous frame").
      legs: :func:`make_leg_joints` of the skeleton.

    Returns:
      :class:`ConstraintState` (with a leading ``N`` for a crowd).
    """
    p = jnp.asarray(positions, jnp.float32)
    if p.ndim == 3:
        return jax.vmap(lambda q: init_constraints(q, legs))(p)
    if p.ndim != 2 or p.shape[-1] != 3:
        raise ValueError(f"positions: expected shape [J, 3] or [N, J, 3], got {p.shape}")
    feet = _feet_of(p, legs)
    z2 = jnp.zeros((2,), jnp.float32)
    return ConstraintState(
        offset=jnp.zeros((3,), jnp.float32), weight=z2, planted=jnp.zeros((2,), bool),
        held=_xz(feet), lock_yaw=yaw_of(feet[:, 1] - feet[:, 0]), roll=z2, heel_min=feet[:, 0, 1],
        low_min=jnp.min(feet[..., 1], axis=-1), prev_feet=feet, drop=jnp.zeros((), jnp.float32))


def _planted(support):
    s = jnp.asarray(support, jnp.int8)
    left = (s == int(Phase.DS)) | (s == int(Phase.LS))
    right = (s == int(Phase.DS)) | (s == int(Phase.RS))
    return jnp.stack([left, right])


def _smooth(w):
    return w * w * (3.0 - 2.0 * w)


def _xz(v):
    return jnp.stack([v[..., 0], v[..., 2]], axis=-1)


def _with_xz(v, xz):
    return jnp.stack([xz[..., 0], v[..., 1], xz[..., 1]], axis=-1)


def _lerp(a, b, t):
    return a + t * (b - a)


def _norm(x):
    return jnp.sqrt(jnp.sum(x * x, axis=-1))


def _step(state: ConstraintState, p, support, legs: LegJoints, prm: ConstraintParams, dt, scale):
    f32 = jnp.float32
    p = jnp.asarray(p, f32)
    dt = jnp.asarray(dt, f32)
    scale = jnp.asarray(scale, f32)
    support = jnp.asarray(support, jnp.int8)
    planted = _planted(support)
    feet = _feet_of(p, legs)  # blended, at the intended root
    # A lock holds while the support plants the foot, and after the support lifts it until the
    # blended foot leaves the floor (a foot the support lifts while the blend still keeps it
    # down, under a stand taking over, stays put); a foot the lock does not hold lands.
    low = jnp.min(feet[..., 1], axis=-1)
    lift = jnp.asarray(prm.lift_height, f32) * scale
    slack = jnp.asarray(prm.slack, f32) * scale
    # Each held foot's gap (the fully locked foot against the blended one at last frame's
    # root), which the root's held return must not build past the slack (below).
    gap = jnp.max(_norm(state.held - _xz(feet + state.offset[None, None, :])), axis=-1)
    rose = low > state.low_min + lift
    holding = planted | (state.planted & ~rose)
    landed = holding & ~state.planted
    low_min = jnp.where(landed, low, jnp.minimum(state.low_min, low))

    # The pivot rolls from the ankle to the toe as the blended heel rises (frozen once lifted).
    ank_y = feet[:, 0, 1]
    heel_min = jnp.where(landed, ank_y, jnp.minimum(state.heel_min, ank_y))
    rise = (ank_y - heel_min) / jnp.maximum(jnp.asarray(prm.heel_rise, f32) * scale, 1e-6)
    roll = jnp.where(landed, 0.0, jnp.where(holding, jnp.maximum(state.roll, jnp.clip(rise, 0.0, 1.0)),
                                            state.roll))
    r = roll[:, None]

    # The support-anchored root: the feet the support keeps planted cancel their mean slide
    # (in double support the body stays between them, where both legs reach best); a foot the
    # lock holds after the support lifted it is leaving and anchors nothing.
    # A foot the support plants while the blended one is still above the floor (a support's
    # phase starts before the heel strikes) is not locked yet: the lock takes the blended
    # foot as it is and anchors nothing until the foot comes within settle_height of the floor
    # (locking it in the air held it where it was and pulled the root after it).
    settle = jnp.asarray(prm.settle_height, f32)
    waiting = holding & (state.weight <= 0.0) & (settle > 0) & (low - jnp.asarray(prm.floor, f32) > settle * scale)
    anchor = planted & state.planted & ~landed & ~waiting
    slide = _xz(_lerp(feet[:, 0], feet[:, 1], r) - _lerp(state.prev_feet[:, 0], state.prev_feet[:, 1], r))
    share = anchor.astype(f32) / jnp.maximum(jnp.sum(anchor.astype(f32)), 1.0)
    off = _xz(state.offset) - jnp.sum(share[:, None] * slide, axis=0)
    # The intended trajectory comes back: quickly while no foot anchors, slowly while one
    # does (the planted legs' IK absorbs it), so the drift of a long walk stays bounded.
    free = ~jnp.any(anchor)
    back = off * (1.0 - jnp.exp(-dt / jnp.maximum(jnp.asarray(prm.restore_time, f32), 1e-6)))
    # While feet anchor, the return pulls them off their locks: it fades out as their gap
    # nears the slack (the drift then waits for the next landing, which starts at no gap).
    room = jnp.clip(1.0 - jnp.max(jnp.where(anchor, gap, 0.0)) / jnp.maximum(slack, 1e-6), 0.0, 1.0)
    cap = jnp.where(free, jnp.asarray(prm.restore_speed, f32),
                    jnp.asarray(prm.restore_speed_held, f32) * room) * scale * dt
    back = back * jnp.minimum(1.0, cap / jnp.maximum(_norm(back), 1e-12))
    off = off - back
    lim = jnp.minimum(jnp.asarray(prm.max_drift, f32) * scale, jnp.asarray(prm.root_tolerance, f32))
    off = off * jnp.minimum(1.0, lim / jnp.maximum(_norm(off), 1e-12))
    offset = jnp.stack([off[0], jnp.zeros((), f32), off[1]])
    q = p + offset[None, :]  # the pose at the moved root

    foot = _rows(q, legs.foot)  # [2, P, 3]: ankle, toe, the rest of the foot
    pivot = _lerp(foot[:, 0], foot[:, 1], r)  # the material point that stays put
    raw_yaw = yaw_of(foot[:, 1] - foot[:, 0])

    def place(held, lock_yaw, s):
        at = _lerp(_xz(pivot), _lerp(held[:, 0], held[:, 1], r), s[:, None])
        return turn_foot(foot, pivot, _with_xz(pivot, at), s * wrap_angle(lock_yaw - raw_yaw))

    # A landing locks the foot where it is now (under whatever lock is still easing out).
    now = place(state.held, state.lock_yaw, _smooth(state.weight))
    release_gap = jnp.max(_norm(now[:, :2] - foot[:, :2]), axis=-1)
    released = ~holding & state.planted & (state.weight > 0)
    grab = landed | waiting  # a waiting lock takes the foot anew every frame
    held = jnp.where(grab[:, None, None], _xz(now[:, :2]), state.held)
    lock_yaw = jnp.where(grab, yaw_of(now[:, 1] - now[:, 0]), state.lock_yaw)
    up = jnp.where(holding, jnp.where(waiting, 0.0, dt / jnp.maximum(jnp.asarray(prm.ease_in, f32), 1e-6)),
                   -dt / jnp.maximum(jnp.asarray(prm.ease_out, f32), 1e-6))
    weight = jnp.clip(state.weight + up, 0.0, 1.0)
    s = _smooth(weight)
    locked = place(held, lock_yaw, jnp.ones_like(s))  # the fully locked foot: next frame's hold
    placed = place(held, lock_yaw, s)

    # Adjust the hips: while a lock pulls an ankle beyond hip_reach of its leg's length, the
    # body (all but the locked feet) goes down until it no longer does, at a bounded speed.
    hip = _rows(q, legs.hip)
    knee = _rows(q, legs.knee)
    length = _norm(knee - hip) + _norm(foot[:, 0] - knee)
    reach = jnp.asarray(prm.hip_reach, f32) * length
    across = _norm(_xz(placed[:, 0] - hip))
    above = hip[:, 1] - placed[:, 0, 1]
    need = jnp.where(reach > across, above - jnp.sqrt(jnp.maximum(reach * reach - across * across, 0.0)), above)
    want = jnp.minimum(jnp.max(jnp.maximum(need, 0.0) * s), jnp.asarray(prm.hip_drop, f32) * scale)
    rate = jnp.asarray(prm.hip_speed, f32) * scale * dt
    drop = jnp.maximum(state.drop + jnp.clip(want - state.drop, -rate, rate), 0.0)
    down = jnp.stack([jnp.zeros((), f32), -drop, jnp.zeros((), f32)])
    q = q + down[None, :]
    hip, knee = hip + down[None, :], knee + down[None, :]

    # The legs: IK where a lock has weight; a free leg keeps its blended foot exactly (and,
    # under lowered hips, bends its knee to reach it: a swinging foot is not lowered).
    target = placed[:, 0]
    # Knee damping: the reach approaches full extension exponentially within knee_soft of it.
    soft = jnp.asarray(prm.knee_soft, f32) * length
    to, dist = target - hip, _norm(target - hip)
    start = length - soft
    eased = start + soft * (1.0 - jnp.exp(-(dist - start) / jnp.maximum(soft, 1e-9)))
    dist2 = jnp.where((soft > 0) & (dist > start), eased, dist)
    aim = hip + to * (dist2 / jnp.maximum(dist, 1e-12))[:, None]
    # A straight blended leg gives no pole: its knee bends towards the foot as the lock placed it
    # (turned by the lock's heading), so it does not fold backwards over a turned foot.
    sol = two_bone_ik(hip, knee, foot[:, 0] + down[None, :], aim, hint=placed[:, 1] - placed[:, 0],
                      max_stretch=prm.max_stretch, straight=prm.knee_straight)
    sol = sol._replace(miss=_norm(sol.ankle - target))
    active = s > 0
    bent = active | (drop > 0)
    new_knee = jnp.where(bent[:, None], sol.knee, knee)
    new_foot = jnp.where(bent[:, None, None], placed + (sol.ankle - target)[:, None, :], foot)
    new = {j: new_knee[s] for s, j in enumerate(legs.knee)}
    new.update({j: new_foot[s, i] for s in (0, 1) for i, j in enumerate(legs.foot[s])})
    out = jnp.stack([new[j] if j in new else q[j] for j in range(q.shape[0])])
    # Reach clamped: a lock the leg cannot reach is dragged to where the ankle got (the foot
    # slides as little as the leg needs, and the slide is measured), never left behind.
    drag = jnp.where((s >= 1.0)[:, None], _xz(sol.ankle - target), 0.0)
    # A held foot the blend carries past the slack (clips planting it at different places,
    # a stance that changes under a double support, a leaving foot the blend walks away
    # with) follows the blended one slowly, by the excess only, while the other foot
    # anchors the root and carries the weight: the gap its release gives back stays near
    # the slack, and a plant within the slack stays exactly put.
    follow = holding & ~landed & (s >= 1.0) & anchor[::-1]
    toward = _xz(_lerp(foot[:, 0], foot[:, 1], r) - _lerp(locked[:, 0], locked[:, 1], r)) - drag
    far = _norm(toward)
    step = jnp.minimum(jnp.asarray(prm.follow_speed, f32) * scale * dt, jnp.maximum(far - slack, 0.0))
    toward = toward * (step / jnp.maximum(far, 1e-12))[:, None]
    drag = drag + jnp.where(follow[:, None], toward, 0.0)
    new_state = ConstraintState(
        offset=offset, weight=weight, planted=holding,
        held=_xz(locked[:, :2]) + drag[:, None, :], lock_yaw=lock_yaw, roll=roll, heel_min=heel_min, low_min=low_min,
        prev_feet=feet, drop=drop)
    report = ConstraintReport(
        weight=s, planted=planted, holding=holding, roll=roll, target=target,
        miss=jnp.where(active, sol.miss, 0.0), stretch=jnp.where(active, sol.stretch, 1.0),
        released=released, release_gap=jnp.where(released, release_gap, 0.0), offset=offset, support=support,
        drop=drop)
    return new_state, out, report


def _contact_support(state: ConstraintState, p, legs: LegJoints, prm: ConstraintParams, dt, scale):
    f32 = jnp.float32
    feet = _feet_of(jnp.asarray(p, f32), legs)
    h = feet[..., 1] - jnp.asarray(prm.floor, f32)  # [2, 2]
    speed = jnp.sqrt(jnp.sum((feet - state.prev_feet) ** 2, axis=-1)) / jnp.asarray(dt, f32)
    toe_low = h[:, 1] < h[:, 0]  # the lowest joint: the toe, else the ankle
    hl = jnp.where(toe_low, h[:, 1], h[:, 0])
    sl = jnp.where(toe_low, speed[:, 1], speed[:, 0])
    scale = jnp.asarray(scale, f32)
    c = (hl < jnp.asarray(prm.contact_height, f32) * scale) & (sl < jnp.asarray(prm.contact_speed, f32) * scale)
    return jnp.where(c[0] & c[1], jnp.int8(Phase.DS), jnp.where(c[1], jnp.int8(Phase.RS),
                     jnp.where(c[0], jnp.int8(Phase.LS), jnp.int8(Phase.FL))))


def _frame_support(state, p, support, legs, prm, dt, scale, contacts, union=None):
    """One character's support for the frame: the one given, with the detected contacts
    added as ``contacts`` says (and where ``union``, as ``"union"`` does);
    ``contacts="all"``: the detected contacts alone."""
    if contacts == "all":
        return _contact_support(state, p, legs, prm, dt, scale)
    if contacts != "none" or union is not None:
        detected = _contact_support(state, p, legs, prm, dt, scale)
        given = support
        support = _fill(given, _settled(state, detected) if contacts == "union" else detected, contacts)
        if union is not None:
            support = jnp.where(union, _fill(given, _settled(state, detected), "union"), support)
    return support


def _frame(state, p, support, legs, prm, dt, scale, contacts, union=None, compiled=False):
    """One character's frame: the support the stage follows (:func:`_frame_support`), then
    :func:`_step` (``compiled``: the compiled step, on a crowd of one)."""
    support = _frame_support(state, p, support, legs, prm, dt, scale, contacts, union)
    if compiled:
        one = functools.partial(jax.tree_util.tree_map, lambda x: x[None])
        res = _step_compiled(one(state), p[None], jnp.asarray(support, jnp.int8)[None], legs, prm, dt,
                             jnp.asarray(scale, jnp.float32)[None])
        return jax.tree_util.tree_map(lambda x: x[0], res)
    return _step(state, p, support, legs, prm, dt, scale)


def _crowd_frame(state, p, support, legs, prm, dt, scale, contacts, union=None, compiled=False):
    """The crowd stage (the one implementation, per frame online and under :func:`_scan`
    offline): :func:`_frame` vmapped over the leading ``N`` axis, or (``compiled``) the
    support of :func:`_frame_support` vmapped, then one compiled step over the crowd."""
    u = jnp.zeros(support.shape, bool) if union is None else union
    if compiled:
        if contacts != "none" or union is not None:
            support = jax.vmap(lambda st, q, s, sc, un: _frame_support(st, q, s, legs, prm, dt, sc, contacts,
                                                                        None if union is None else un))(
                state, p, support, scale, u)
        return _step_compiled(state, p, jnp.asarray(support, jnp.int8), legs, prm, dt, scale)
    return jax.vmap(lambda st, q, s, sc, un: _frame(st, q, s, legs, prm, dt, sc, contacts,
                                                     None if union is None else un))(state, p, support, scale, u)


def _params_vector(prm: ConstraintParams):
    """``float32[P]``: the parameters in the compiled call's order (:data:`fast.CONSTRAINTS_PARAMS`)."""
    return jnp.stack([jnp.asarray(getattr(prm, f), jnp.float32) for f in _fast.CONSTRAINTS_PARAMS])


def _crowd_step_jax(state, p, support, legs, prm, dt, scale):
    """:func:`_step` vmapped over the crowd (the compiled step's reference and its gradient)."""
    return jax.vmap(lambda st, q, s, sc: _step(st, q, s, legs, prm, dt, sc))(state, p, support, scale)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def _step_compiled(state, p, support, legs, prm, dt, scale):
    """:func:`_step` over a crowd (``[N, ...]``; ``support int8[N]``, ``scale float32[N]``) as
    one custom call of the compiled CPU stage (``crowdsync/_engine/fast/constraints.cc``);
    its derivatives are the JAX step's (its JVP, recomputed: a gradient then has the JAX
    step's zeros where an output is not used, not a zero cotangent times its NaNs)."""
    sup = jnp.asarray(support, jnp.int8)
    res = _fast.constraints(state._asdict(), _compiled_inputs(p, sup, legs, prm, dt, scale))
    return _compiled_result(res, sup)


def _compiled_inputs(p, support, legs, prm, dt, scale):
    """The compiled constraint call's inputs by name (:func:`crowdsync._engine.fast.constraints`)."""
    return dict(positions=p, support=support, scale=scale, dt=dt, params=_params_vector(prm),
                legs=_fast.constraints_legs(legs))


def _compiled_result(res, sup):
    """``(state, positions, report)`` from the compiled constraint call's outputs by name."""
    new = ConstraintState(**{f: res[f] for f in ConstraintState._fields})
    report = ConstraintReport(
        weight=res["report_weight"], planted=res["report_planted"], holding=new.planted, roll=new.roll,
        target=res["target"], miss=res["miss"], stretch=res["stretch"], released=res["released"],
        release_gap=res["release_gap"], offset=new.offset, support=sup, drop=new.drop)
    return new, res["out"], report


@_step_compiled.defjvp
def _step_compiled_jvp(legs, primals, tangents):
    state, p, support, prm, dt, scale = primals
    out = _step_compiled(state, p, support, legs, prm, dt, scale)
    _, dout = jax.jvp(lambda st, q, s, pr, d, sc: _crowd_step_jax(st, q, jnp.asarray(s, jnp.int8), legs, pr, d, sc),
                      primals, tangents)
    return out, dout


BACKENDS = _fast.BACKENDS
"""The constraint stage's backends, as :func:`crowdsync.pose.pose_frame`'s."""


def _compiled_for(backend: str, legs: LegJoints, joints: int) -> bool:
    """Whether the stage runs the compiled CPU step (``backend`` as :func:`pose_frame`'s)."""
    why = None if backend == "xla" else _fast.constraints_supports(legs, joints)
    return _fast.use_compiled(backend, "constraint stage", why, "constrain these legs")


@functools.partial(jax.jit, static_argnames=("legs", "contacts", "compiled"))
def _step_jit(state, p, support, legs, prm, dt, scale, contacts, compiled=False):
    f32 = jnp.float32
    return _frame(state, jnp.asarray(p, f32), jnp.asarray(support, jnp.int8), legs, prm, jnp.asarray(dt, f32),
                  jnp.asarray(scale, f32), contacts, compiled=compiled)


@functools.partial(jax.jit, static_argnames=("legs", "contacts", "compiled"))
def _crowd_step(state, p, support, legs, prm, dt, scale, contacts, compiled=False):
    return _crowd_frame(state, p, support, legs, prm, dt, scale, contacts, compiled=compiled)


def _crowd_step_inputs(n, support, dt, scale):
    """``support`` and ``scale`` (shape ``[]`` or ``[N]``, any dtype) broadcast to ``[N]``, and
    ``dt``, cast inside a trace: ``(support int8[N], dt float32, scale float32[N])``."""
    f32 = jnp.float32
    return (jnp.broadcast_to(jnp.asarray(support, jnp.int8), (n,)), jnp.asarray(dt, f32),
            jnp.broadcast_to(jnp.asarray(scale, f32), (n,)))


def _crowd_step_traced(state, p, support, legs, prm, dt, scale, contacts, compiled=False):
    """:func:`apply_support_constraints`' crowd frame inside a trace: the inputs as given (host
    or device arrays of any dtype) cast and broadcast here (:func:`_crowd_step_inputs`), inside
    the jitted program, then :func:`_crowd_frame` (so a frame dispatches no JAX operation of
    its own before the one call)."""
    p = jnp.asarray(p, jnp.float32)
    sup, dt, sc = _crowd_step_inputs(p.shape[0], support, dt, scale)
    return _crowd_frame(state, p, sup, legs, prm, dt, sc, contacts, compiled=compiled)


_crowd_step_jit = jax.jit(_crowd_step_traced, static_argnames=("legs", "contacts", "compiled"))


@functools.partial(jax.jit, static_argnames=("legs",))
def _contact_jit(state, p, legs, prm, dt, scale):
    if p.ndim == 3:
        return jax.vmap(_contact_support, in_axes=(0, 0, None, None, None, 0))(state, p, legs, prm, dt, scale)
    return _contact_support(state, p, legs, prm, dt, scale)


@functools.lru_cache(maxsize=32)
def _on_device(prm: ConstraintParams) -> ConstraintParams:
    """``prm`` with its fields as float32 device scalars (kept per parameter set): a per-frame
    call then passes them as they are instead of converting every field's Python float each frame
    (a fifth of the compiled stage's cost at 1 000 characters). The same traced float32
    values inside the jitted stage, so the same results."""
    return jax.device_put(jax.tree_util.tree_map(np.float32, prm))


def _frame_params(prm: ConstraintParams) -> ConstraintParams:
    try:
        return _on_device(prm)
    except TypeError:  # fields that are not hashable (arrays, tracers): as they are
        return prm


def _check(positions, legs):
    """``positions`` as an array without a device operation (cast inside the jitted call)."""
    if not isinstance(legs, LegJoints):
        raise TypeError(f"legs: expected a LegJoints (make_leg_joints), got {type(legs).__name__}")
    p = host_array(positions, np.float32)
    if p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise ValueError(f"positions: expected shape [J, 3] or [N, J, 3], got {p.shape}")
    return p


def apply_support_constraints(state: ConstraintState, positions, support, legs: LegJoints, *,
                              dt, scale, params: ConstraintParams | None = None, contacts: str = "none",
                              backend: str = "auto"):
    """One frame of the support constraints (module docstring).

    The footstep events are the changes of the support (``Frame.footsteps`` reports the
    same edges): the stage follows them from its own state, so it needs only
    ``Frame.support``; it lets a lock go only once the blended foot has left the floor.

    Args:
      state: :func:`init_constraints`, then the previous call's state.
      positions: ``float32[J, 3]`` (one character) or ``float32[N, J, 3]`` (a crowd) the
        blended pose in world metres, Y up, its root on the intended trajectory.
      support: ``int8[]`` or ``int8[N]`` the phase that plants the feet (``Frame.support``;
        or :func:`contact_support` for an engine without synchronization).
      legs: :func:`make_leg_joints` of the skeleton (static).
      dt: seconds since the previous frame.
      scale: ``float32[]`` or ``float32[N]`` leg length in metres.
      params: :class:`ConstraintParams` (default: its defaults).
      contacts: (static) how the contacts :func:`contact_support` detects on the pose add
        to ``support``: ``"none"``; ``"flight"``, where the support is ``FL`` (the algebra
        makes a blend ``FL`` as soon as one of its motions is in flight, which says
        nothing about the feet the others plant); ``"union"``, every foot either plants
        (except that a foot whose lock is still easing out is not planted again by a
        detected contact).
      backend: ``"auto"`` (default): the compiled CPU step where it is available (JAX on
        the CPU, the crowd's compiled frame built, legs it holds), else the JAX step;
        ``"xla"``: always the JAX step; ``"cpu"``: the compiled step, or an error when it
        cannot run (module docstring). The two agree to float32 rounding.

    Returns:
      ``(state, positions float32[..., J, 3], report ConstraintReport)``.
    """
    p = _check(positions, legs)
    prm = _frame_params(ConstraintParams() if params is None else params)
    sup = host_array(support, np.int8)
    sc = host_array(scale, np.float32)
    dt = host_scalar(dt)
    compiled = _compiled_for(backend, legs, p.shape[-2])
    if p.ndim == 3:
        return _crowd_step_jit(state, p, sup, legs, prm, dt, sc, _check_mode(contacts), compiled=compiled)
    return _step_jit(state, p, sup, legs, prm, dt, sc, _check_mode(contacts), compiled=compiled)


def contact_support(state: ConstraintState, positions, legs: LegJoints, *, dt, scale,
                    params: ConstraintParams | None = None):
    """The support from contacts detected on the blended pose (causally).

    The project's contact rule on this frame: a foot is down when its lowest joint (ankle
    or toe) is within ``contact_height`` leg lengths of ``floor`` and moved slower than
    ``contact_speed`` leg lengths per second since the previous frame (``state.prev_feet``).

    Args:
      state, positions, legs, dt, scale, params: as for :func:`apply_support_constraints`.

    Returns:
      ``int8[...]`` phase codes (``DS``, ``LS``, ``RS``, ``FL``) to pass to it.
    """
    p = _check(positions, legs)
    prm = ConstraintParams() if params is None else params
    sc = jnp.asarray(scale, jnp.float32)
    if p.ndim == 3:
        sc = jnp.broadcast_to(sc, p.shape[:1])
    return _contact_jit(state, p, legs, prm, jnp.float32(dt), sc)


CONTACT_MODES = ("none", "flight", "union")
"""How detected contacts may add to the support: never; where it is ``FL``; everywhere."""


def _settled(state: ConstraintState, detected):
    """``detected`` without the feet whose lock is easing out (released, weight still > 0).

    Where the stand is blended in, the contacts detected on the pose join the support; the
    contact rule's height band is wide, so a foot that has just been let go and is lifting
    would be detected again and locked wherever the ease has it (carrying its gap into a
    new plant). Only the synchronized support may plant it again before the ease is over.
    """
    p = _planted(detected) & ~(~state.planted & (state.weight > 0))
    return jnp.where(p[0] & p[1], jnp.int8(Phase.DS), jnp.where(p[1], jnp.int8(Phase.RS),
                     jnp.where(p[0], jnp.int8(Phase.LS), jnp.int8(Phase.FL))))


def _fill(support, detected, mode: str):
    """The support with the contacts detected on the pose added as ``mode`` says."""
    if mode == "none":
        return support
    if mode == "flight":
        return jnp.where(support == int(Phase.FL), detected, support)
    p = _planted(support) | _planted(detected)
    return jnp.where(p[0] & p[1], jnp.int8(Phase.DS), jnp.where(p[1], jnp.int8(Phase.RS),
                     jnp.where(p[0], jnp.int8(Phase.LS), jnp.int8(Phase.FL))))


def _check_mode(contacts):
    if contacts not in CONTACT_MODES:
        raise ValueError(f"contacts: expected one of {CONTACT_MODES}, got {contacts!r}")
    return contacts


@functools.partial(jax.jit, static_argnames=("legs", "contacts", "unions", "compiled"))
def _scan(positions, support, union, legs, prm, dt, scale, contacts, unions=True, compiled=False):
    """The stage over ``F`` frames: a ``lax.scan`` of the per-frame stage, the crowd's
    (:func:`_crowd_frame`) for positions ``[F, N, J, 3]`` (support and union ``[F, N]``,
    scale ``[N]``), one character's (:func:`_frame`) for ``[F, J, 3]``; ``compiled``: the
    compiled step, as the per-frame calls take it."""
    crowd = positions.ndim == 4
    frame = _crowd_frame if crowd else _frame

    def body(state, x):
        p, sup, uni = x
        state, out, rep = frame(state, p, sup, legs, prm, dt, scale, contacts, uni if unions else None,
                                compiled=compiled)
        return state, (out, rep)

    _, (out, rep) = jax.lax.scan(body, init_constraints(positions[0], legs), (positions, support, union))
    return out, rep


def _check_support(support, shape):
    sup = np.asarray(support)
    if sup.shape != shape:
        raise ValueError(f"support: expected shape {shape}, got {sup.shape}")
    if not np.issubdtype(sup.dtype, np.integer):
        raise TypeError(f"support: phase codes must be integers, got dtype {sup.dtype}")
    if sup.size and (sup.min() < 0 or sup.max() > int(Phase.ERR)):
        bad = sup[(sup < 0) | (sup > int(Phase.ERR))][0]
        raise ValueError(f"support: phase code {int(bad)} out of range [0, 5)")
    return sup


def constrain_crowd(positions, legs: LegJoints, *, dt, scale, support=None, contacts: str = "none",
                    params: ConstraintParams | None = None, union=None, backend: str = "auto"):
    """The stage over a whole crowd's clips at once (offline): a scan over frames of the
    crowd stage, the same as calling :func:`apply_support_constraints` with the crowd's
    frame after frame.

    Args:
      positions: ``float32[F, N, J, 3]`` the blended poses of ``N`` characters, world metres.
      legs: :func:`make_leg_joints` of the skeleton.
      dt: seconds per frame.
      scale: ``float32[N]`` (or one float) leg lengths in metres.
      support: ``int[F, N]`` the synchronized support, or None to drive the locks from
        contacts detected on ``positions`` (:func:`contact_support`).
      contacts: as for :func:`apply_support_constraints` (ignored without a support).
      params: :class:`ConstraintParams` (one for the crowd).
      union: ``bool[F, N]`` or None: frames where the detected contacts add to ``support``
        as ``contacts="union"`` does whatever ``contacts`` says (e.g. where the neutral
        stand is blended in).
      backend: as for :func:`apply_support_constraints` (the same choice, so offline and
        online run the same step).

    Returns:
      ``(positions float32[F, N, J, 3], report ConstraintReport with leading [F, N] axes)``.

    Raises:
      ValueError: bad shapes or phase codes.
    """
    p = _clip_positions(positions, legs, "[F, N, J, 3]")
    f, n = p.shape[:2]
    sc = np.broadcast_to(np.asarray(scale, np.float32), (n,))
    return _run(p, (f, n), legs, dt, sc, support, contacts, params, union, backend)


def _clip_positions(positions, legs, spec: str):
    """``positions`` as float32 of the shape ``spec`` names (``"[F, J, 3]"`` or
    ``"[F, N, J, 3]"``, F >= 1), with ``legs`` a :class:`LegJoints`."""
    if not isinstance(legs, LegJoints):
        raise TypeError(f"legs: expected a LegJoints (make_leg_joints), got {type(legs).__name__}")
    p = jnp.asarray(positions, jnp.float32)
    if p.ndim != spec.count(",") + 1 or p.shape[-1] != 3 or p.shape[0] < 1:
        raise ValueError(f"positions: expected shape {spec} with F >= 1, got {p.shape}")
    return p


def _run(p, shape, legs, dt, scale, support, contacts, params, union, backend):
    prm = ConstraintParams() if params is None else params
    compiled = _compiled_for(backend, legs, p.shape[-2])
    contacts = "all" if support is None else _check_mode(contacts)
    sup = np.zeros(shape, np.int8) if support is None else _check_support(support, shape)
    uni = np.zeros(shape, bool) if union is None else np.asarray(union)
    if uni.shape != shape or uni.dtype != bool:
        raise ValueError(f"union: expected bool{list(shape)}, got {uni.dtype}{list(uni.shape)}")
    return _scan(p, jnp.asarray(sup, jnp.int8), jnp.asarray(uni), legs, prm, jnp.float32(dt),
                 jnp.asarray(scale, jnp.float32), contacts, unions=union is not None, compiled=compiled)


def _crowd_clip(positions, support, legs, prm, dt, scale, contacts, compiled=False):
    """:func:`_scan` of the crowd stage with characters first (``[S, F, J, 3]``, ``[S, F]``,
    ``[S]``; no union), outputs characters first."""
    out, rep = _scan(jnp.swapaxes(positions, 0, 1), jnp.swapaxes(support, 0, 1),
                     jnp.zeros(support.shape[::-1], bool), legs, prm, dt, scale, contacts, unions=False,
                     compiled=compiled)
    return jnp.swapaxes(out, 0, 1), jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rep)


def constrain_clip(positions, legs: LegJoints, *, dt, scale, support=None, contacts: str = "none",
                   params: ConstraintParams | None = None, union=None, backend: str = "auto"):
    """The stage over one character's whole clip, frame after frame (offline; the same as
    calling :func:`apply_support_constraints` on every frame, and as :func:`constrain_crowd`
    for a crowd of one).

    Args:
      positions: ``float32[F, J, 3]`` the blended poses, world metres.
      legs: :func:`make_leg_joints` of the skeleton.
      dt: seconds per frame.
      scale: leg length in metres.
      support: ``int[F]`` the synchronized support (``Timeline.support``), or None to drive
        the locks from contacts detected on ``positions`` (:func:`contact_support`).
      contacts: how contacts detected on the pose add to ``support``
        (:func:`apply_support_constraints`; ignored without a support).
      params: :class:`ConstraintParams`.
      union: ``bool[F]`` or None: frames where the detected contacts add to ``support`` as
        ``contacts="union"`` does whatever ``contacts`` says (e.g. where the neutral stand is
        blended in: it stands in double support but is not part of the synchronized support).
      backend: as for :func:`apply_support_constraints`.

    Returns:
      ``(positions float32[F, J, 3], report ConstraintReport with a leading F axis)``.

    Raises:
      ValueError: bad shapes or phase codes.
    """
    p = _clip_positions(positions, legs, "[F, J, 3]")
    return _run(p, (p.shape[0],), legs, dt, scale, support, contacts, params, union, backend)


# --- measuring the stage (host-side) ----------------------------------------------------------

POP_LIMIT = 0.05
"""A release gap above this (metres) counts as a foot pop."""
MISS_LIMIT = 0.02
"""An IK ankle more than this (metres) short of its target counts as a miss."""


def constraint_metrics(raw, constrained, report: ConstraintReport, fps: float, legs: LegJoints,
                       frames: slice | None = None) -> dict:
    """How well a constrained clip keeps its planted feet, and at what cost (NumPy).

    Measured on ``frames`` over the (foot, frame) pairs the lock holds at full weight:

    * ``slide_raw_cm_s`` / ``slide_cm_s``: mean horizontal toe speed there before and after
      the stage (cm/s; the slide a planted foot shows);
    * ``gaps_m``: the release gap of every release (what the ease-out absorbs; a lock that
      pins a foot far from its pose shows here however gently it lets go), with ``pops``,
      how many exceed :data:`POP_LIMIT`;
    * ``locked``, ``misses``: locked pairs and how many the IK left more than
      :data:`MISS_LIMIT` short; ``stretched`` (bones lengthened) and ``max_stretch``;
    * ``drift_mean_m`` / ``drift_max_m``: the root's distance from its intended trajectory.

    Args:
      raw: ``float[F, J, 3]`` the blended poses.
      constrained: ``float[F, J, 3]`` the stage's output.
      report: the stage's :class:`ConstraintReport` (leading ``F``).
      fps: frames per second.
      legs: the skeleton's :class:`LegJoints`.
      frames: the frames to measure (default all).
    """
    fr = slice(None) if frames is None else frames
    rep = jax.tree_util.tree_map(lambda x: np.asarray(x)[fr], report)
    toe = list(legs.toe)

    def speed(p):
        q = np.asarray(p, np.float64)[:, toe][:, :, [0, 2]]
        v = np.zeros(q.shape[:2])
        v[1:] = np.linalg.norm(np.diff(q, axis=0), axis=-1) * fps
        return v[fr]

    locked = rep.holding & (rep.weight >= 1.0 - 1e-6)
    locked[:1] = False  # the first frame's speed is not measured
    gaps = rep.release_gap[rep.released]
    n = int(locked.sum())
    drift = np.linalg.norm(rep.offset, axis=-1)
    return dict(
        locked=n, misses=int((rep.miss[locked] > MISS_LIMIT).sum()),
        stretched=int((rep.stretch[locked] > 1.0 + 1e-4).sum()),
        max_stretch=float(rep.stretch[locked].max()) if n else 1.0,
        slide_raw_cm_s=float(100 * speed(raw)[locked].mean()) if n else float("nan"),
        slide_cm_s=float(100 * speed(constrained)[locked].mean()) if n else float("nan"),
        gaps_m=[float(g) for g in gaps], pops=int((gaps > POP_LIMIT).sum()),
        drift_mean_m=float(drift.mean()) if drift.size else 0.0,
        drift_max_m=float(drift.max()) if drift.size else 0.0)


def compare_locks(synchronized, support, naive, legs: LegJoints, *, dt: float, scale, feet: FootJoints,
                  params: ConstraintParams | None = None, contacts: str = "flight", backend: str = "auto") -> dict:
    """Synchronized blends with the support lock against naive ones with the contact lock.

    For ``S`` characters (a demo's crowd): the synchronized poses go through the stage driven
    by their support (``contacts`` as for :func:`apply_support_constraints`), the naive ones
    through the same stage driven by contacts detected on their pose, and all four (each
    raw, each constrained) are measured with the GMD skating ratio at ``y = 0`` and at
    each character's lowest toe, and with :func:`constraint_metrics` (pooled over the crowd).

    Args:
      synchronized: ``float[S, F, J, 3]`` the synchronized crowd's world poses.
      support: ``int[S, F]`` its ``Frame.support``.
      naive: ``float[S, F, J, 3]`` the same crowd blended without synchronization.
      legs: :func:`make_leg_joints` of the skeleton.
      dt: seconds per frame.
      scale: ``float[S]`` leg lengths in metres.
      feet: the skeleton's :class:`~crowdsync.motion.FootJoints` (the toes are measured).
      params: :class:`ConstraintParams`.
      backend: as for :func:`apply_support_constraints`.

    Returns:
      ``{"synchronized" | "naive": {"raw" | "lock": dict(ratio_y0, ratio_window, ...)}}``,
      ``"lock"`` with the pooled :func:`constraint_metrics` (``slide_cm_s``, ``slide_raw_cm_s``
      (the raw pose's toe speed on the same locked frames), ``pops``,
      ``gaps_m``, ``misses``, ``locked``, ``drift_max_m``) and the constrained positions
      under ``"positions"`` (``float32[S, F, J, 3]``).
    """
    from ._metrics import skating_ratio

    sync = np.asarray(synchronized, np.float32)
    nai = np.asarray(naive, np.float32)
    sup = np.asarray(support)
    if sync.ndim != 4 or nai.shape != sync.shape or sup.shape != sync.shape[:2]:
        raise ValueError(f"synchronized, naive, support: expected [S, F, J, 3] twice and [S, F], got "
                         f"{sync.shape}, {nai.shape}, {sup.shape}")
    sc = np.broadcast_to(np.asarray(scale, np.float32), sync.shape[:1])
    fps = 1.0 / float(dt)

    def ratios(p):
        return dict(ratio_y0=float(np.mean(skating_ratio(p, fps, feet, floor=0.0).ratio)),
                    ratio_window=float(np.mean(skating_ratio(p, fps, feet).ratio)))

    if not isinstance(legs, LegJoints):
        raise TypeError(f"legs: expected a LegJoints (make_leg_joints), got {type(legs).__name__}")
    if not np.issubdtype(sup.dtype, np.integer):
        raise TypeError(f"support: phase codes must be integers, got dtype {sup.dtype}")
    if sup.size and (sup.min() < 0 or sup.max() > int(Phase.ERR)):
        bad = sup[(sup < 0) | (sup > int(Phase.ERR))][0]
        raise ValueError(f"support: phase code {int(bad)} out of range [0, 5)")
    prm = ConstraintParams() if params is None else params
    compiled = _compiled_for(backend, legs, sync.shape[-2])
    # Both crowds in one vmapped call (the same as constrain_clip on each character): the
    # naive one with a support of flight everywhere, which "flight" and "union" both replace
    # by the contacts detected on the pose (the lock constrain_clip drives without a support).
    mode = "flight" if _check_mode(contacts) == "none" else contacts
    s = sync.shape[0]
    drive = np.concatenate([sup, np.full(sup.shape, int(Phase.FL))]).astype(np.int8)
    done2, reps2 = _crowd_clip(jnp.asarray(np.concatenate([sync, nai])), jnp.asarray(drive), legs, prm,
                               jnp.float32(dt), jnp.asarray(np.concatenate([sc, sc])),
                               mode if contacts != "none" else "none", compiled)
    if contacts == "none":  # the naive half needs the detected contacts
        done_n, reps_n = _crowd_clip(jnp.asarray(nai), jnp.asarray(drive[s:]), legs, prm, jnp.float32(dt),
                                     jnp.asarray(sc), mode, compiled)
        done2 = jnp.concatenate([done2[:s], done_n])
        reps2 = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:s], b]), reps2, reps_n)
    done2, reps2 = np.asarray(done2), jax.tree_util.tree_map(np.asarray, reps2)
    out = {}
    for name, pos, part in (("synchronized", sync, slice(0, s)), ("naive", nai, slice(s, 2 * s))):
        done = done2[part]
        reps = jax.tree_util.tree_map(lambda x: x[part], reps2)
        mets = [constraint_metrics(pos[i], done[i], jax.tree_util.tree_map(lambda x: x[i], reps), fps, legs)
                for i in range(pos.shape[0])]
        n = sum(m["locked"] for m in mets)
        gaps = [g for m in mets for g in m["gaps_m"]]
        lock = dict(ratios(done), locked=n, misses=sum(m["misses"] for m in mets),
                    slide_cm_s=sum(m["slide_cm_s"] * m["locked"] for m in mets if m["locked"]) / max(n, 1),
                    slide_raw_cm_s=sum(m["slide_raw_cm_s"] * m["locked"] for m in mets if m["locked"])
                    / max(n, 1),
                    gaps_m=gaps, pops=sum(m["pops"] for m in mets),
                    drift_max_m=max(m["drift_max_m"] for m in mets), positions=done)
        out[name] = dict(raw=ratios(pos), lock=lock)
    return out


CONSTRAINED = (("synchronized", "lock", "synchronized + support lock"),
               ("naive", "lock", "naive + contact lock"),
               ("synchronized", "raw", "synchronized raw"),
               ("naive", "raw", "naive raw"))
"""The four versions the constraint comparison reports: (compare_locks key, raw or lock, label)."""


def lock_table(locks: dict) -> dict:
    """A :func:`compare_locks` result as a table, one row per version label
    (:data:`CONSTRAINED`): its skating at both height datums and, for the locked ones, the
    planted feet's slide, the pops at release and what the lock cost."""
    table = {}
    for key, kind, label in CONSTRAINED:
        m = locks[key][kind]
        row = {"ratio_y0": m["ratio_y0"], "ratio_window": m["ratio_window"]}
        if kind == "lock":
            gaps = np.asarray(m["gaps_m"], np.float64)
            row.update(slide_cm_s=m["slide_cm_s"], locked_foot_frames=m["locked"], misses=m["misses"],
                       releases=int(gaps.size), pops=m["pops"],
                       release_gap_mean_m=float(gaps.mean()) if gaps.size else 0.0,
                       release_gap_p95_m=float(np.percentile(gaps, 95)) if gaps.size else 0.0,
                       drift_max_m=m["drift_max_m"])
        else:
            # The raw pose's toe speed on the frames its own lock holds.
            row["slide_cm_s"] = locks[key]["lock"]["slide_raw_cm_s"]
        table[label] = row
    table["what"] = ("GMD skating ratio with the floor at y = 0 and at each character's lowest toe; "
                     "slide: mean horizontal toe speed over the foot-frames the lock holds (the raw "
                     "rows measure the unconstrained pose there); pops: releases whose gap exceeds "
                     f"{100 * POP_LIMIT:g} cm; misses: locked foot-frames the IK left more than "
                     f"{100 * MISS_LIMIT:g} cm short")
    return table


# --- what a lock costs the legs (host-side) ---------------------------------------------------

STRAIGHT_KNEE_DEG = 178.0
"""A knee opened beyond this (degrees between thigh and shin: 180 is straight) counts as straight."""
HYPEREXTENSION_M = 0.005
"""A knee more than this (metres) behind its hip-ankle line counts as hyperextended."""


def knee_angles(positions, legs: LegJoints) -> np.ndarray:
    """``float64[..., 2]``: the (left, right) knee angles in degrees (180: a straight leg)
    of poses ``float[..., J, 3]``."""
    p = np.asarray(positions, np.float64)
    hip, knee, ankle = (p[..., list(j), :] for j in (legs.hip, legs.knee, legs.ankle))
    a, b = hip - knee, ankle - knee
    c = np.sum(a * b, -1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def knee_behind(positions, legs: LegJoints) -> np.ndarray:
    """``float64[..., 2]``: how far (metres) each knee is *behind* its hip-ankle line
    (negative: in front, where a knee bends), "forwards" being the foot's direction (ankle
    to toe) made perpendicular to that line. 0 where the foot has no toe."""
    p = np.asarray(positions, np.float64)
    hip, knee, ankle, toe = (p[..., list(j), :] for j in (legs.hip, legs.knee, legs.ankle, legs.toe))
    u = ankle - hip
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
    fwd = toe - ankle
    fwd = fwd - np.sum(fwd * u, -1, keepdims=True) * u
    n = np.linalg.norm(fwd, axis=-1, keepdims=True)
    fwd = np.where(n > 1e-9, fwd / np.maximum(n, 1e-12), 0.0)
    off = knee - hip
    off = off - np.sum(off * u, -1, keepdims=True) * u
    return -np.sum(off * fwd, -1)


def lock_costs(raw, constrained, report: ConstraintReport, legs: LegJoints, *, fps: float) -> dict:
    """What the stage cost the legs and the root, pooled over characters (NumPy).

    Args:
      raw: ``float[F, N, J, 3]`` (or ``[F, J, 3]``) the blended poses.
      constrained: the same shape: the stage's output (or a refitted pose's joints).
      report: the stage's :class:`ConstraintReport` (leading ``[F, N]`` or ``[F]``).
      legs: the skeleton's :class:`LegJoints`.
      fps: frames per second.

    Returns:
      ``dict``: ``straight_knee_share`` / ``straight_knee_share_raw`` (leg-frames with the
      knee above :data:`STRAIGHT_KNEE_DEG`), ``hyperextension_share`` /
      ``hyperextension_share_raw`` (knee behind its hip-ankle line by more than
      :data:`HYPEREXTENSION_M`), ``drift_mean_m`` / ``drift_max_m`` (the root's distance
      from its trajectory), ``releases`` and ``pops`` (release gaps above
      :data:`POP_LIMIT`), ``locked`` foot-frames and ``miss_share`` (of them, the IK left
      more than :data:`MISS_LIMIT` short), ``max_stretch``.
    """
    r = np.asarray(raw, np.float64)
    c = np.asarray(constrained, np.float64)
    if r.shape != c.shape or r.ndim not in (3, 4):
        raise ValueError(f"raw, constrained: expected one shape [F, N, J, 3] (or [F, J, 3]), got {r.shape}, {c.shape}")
    rep = jax.tree_util.tree_map(np.asarray, report)
    del fps  # (kept in the signature: per-second figures join here)
    locked = rep.holding & (rep.weight >= 1.0 - 1e-6)
    gaps = rep.release_gap[rep.released]
    drift = np.linalg.norm(rep.offset, axis=-1)
    n = int(locked.sum())
    return dict(
        straight_knee_share=float((knee_angles(c, legs) > STRAIGHT_KNEE_DEG).mean()),
        straight_knee_share_raw=float((knee_angles(r, legs) > STRAIGHT_KNEE_DEG).mean()),
        hyperextension_share=float((knee_behind(c, legs) > HYPEREXTENSION_M).mean()),
        hyperextension_share_raw=float((knee_behind(r, legs) > HYPEREXTENSION_M).mean()),
        drift_mean_m=float(drift.mean()), drift_max_m=float(drift.max()),
        releases=int(gaps.size), pops=int((gaps > POP_LIMIT).sum()), locked=n,
        miss_share=float((rep.miss[locked] > MISS_LIMIT).mean()) if n else 0.0,
        max_stretch=float(rep.stretch[locked].max()) if n else 1.0)

"""Built-in clips: a kinematic generator of the project's own motions.

Eleven motions, deterministic and fast, on an 18-joint skeleton named in the CMU/cgspeed
"mb2" convention (``Hips``, ``LeftUpLeg``, ``LeftLeg``, ``LeftFoot``, ``LeftToeBase``, ...):

===========  =======  ==============================  =====================================
name         cyclic   phases (durations at 60 fps)    motion
===========  =======  ==============================  =====================================
walk         yes      DS RS DS LS (.117 .433 ...)     1.1 s cycle, 1.3 m/s
run          yes      RS FL LS FL (.25 .10 ...)       0.7 s cycle, 3.0 m/s, with flight
idle         yes      DS (2.0)                        standing, breathing sway
jump         no       DS FL DS (.39 .30 .31)          two-footed jump 0.3 m forward, 1 s
hop_left     yes      LS FL (.367 .233)               hops on the left foot, 0.5 m/s
hop_right    yes      RS FL (.367 .233)               the mirror of ``hop_left``
punch        no       DS (1.2)                        a right straight punch, feet planted
shuffle      yes      DS RS DS LS (.3 .3 .3 .3)       1.2 s cycle, 0.35 m/s, short quick steps
slow_walk    yes      DS RS DS LS (.2 .45 .2 .45)     1.3 s cycle, 0.7 m/s
jog          yes      RS FL LS FL (.333 .067 ...)     0.8 s cycle, 2.0 m/s, with flight
sprint       yes      RS FL LS FL (.2 .1 .2 .1)       0.6 s cycle, 4.5 m/s, with flight
===========  =======  ==============================  =====================================

The locomotion clips form a ladder of speeds (0.35, 0.7, 1.3, 2.0, 3.0, 4.5 m/s) close
enough that :class:`crowdsync.LocomotionController` covers 0.3 to 5.6 m/s with playback
rates in [0.8, 1.25], blending neighbours where a speed falls between two.

How the motions are built. The feet are animated first, in world space: a foot in contact
is *exactly* still (same float32 position on every frame of a stance, so no slide at all),
and a swing is a cubic Hermite curve that leaves and reaches the floor with a set 3-D
speed (2.4 m/s: a foot that leaves the floor is moving). The root follows a designed
path (gait oscillation, ballistic flight), lowered where needed so that both legs reach
their feet; knees come from analytic two-bone inverse kinematics, arms and torso from
forward kinematics, so every bone keeps its length on every frame. The pelvis keeps its
orientation and the torso leans and turns at the spine joint, so each motion is also an
exact rotation rig: its local joint rotations (``Motion.rotations``, derived from the
positions by :func:`crowdsync._geometry.rig.local_rotations_from_positions` on the rest
offsets :data:`REST_OFFSETS`) reproduce the positions by forward kinematics.

Exact phases. Every event (a strike or a lift-off) is scheduled midway between two frames,
so each frame is unambiguously in contact or not, and phase durations are whole numbers
of frames (the nominal durations above rounded to the frame rate). This is the convention
of :func:`crowdsync.motion._contacts.phases_from_contacts` (boundaries between frames), so the
generator's clips are what an exact detector recovers. A cyclic motion of ``F`` frames
covers one cycle of ``F / fps`` seconds (frame ``F`` would be frame 0 again, moved by the
cycle's displacement); a non-cyclic one spans ``(F - 1) / fps``.

With the lift-off/strike speed ``V`` of 2.4 m/s, a frame next to an event has a
central-difference speed near ``V/4`` on the contact side and ``3V/4`` on the other, and
the free foot of a hop is held 0.3 m up, so the contact rule of
:mod:`crowdsync.motion._contacts` recovers every frame exactly for any speed threshold from 0.8
to 1.5 leg lengths per second (the default is 1.3) with any height threshold below 0.34
leg lengths (default 0.2), at any frame rate from 24 to 120 fps (at 24 and 30 fps the
slow walk, shuffle and sprint keep that range narrower, 0.85 to 1.4; the defaults recover
every clip exactly at every rate). Feet leave and meet the
floor steeply (75° for the walk, 69° for the run), so the GMD foot-skating ratio
(:mod:`crowdsync.pose._metrics`) above the true floor (``floor=0``) is 0 for every clip at
those rates; with the default "lowest foot height" datum, which sits at the toe joint
2.5 cm above the floor, the walk reads up to 0.1 at some rates, as the shared CMU
captures do (0 to 0.12).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .._engine.algebra import Phase
from .._engine.clips import Clip, ClipLibrary
from .._geometry.rig import local_rotations_from_positions
from ._motion import FootJoints, Motion
from ._skeleton import normalize

JOINT_NAMES: tuple[str, ...] = (
    "Hips",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "Spine", "Neck", "Head",
    "LeftArm", "LeftForeArm", "LeftHand",
    "RightArm", "RightForeArm", "RightHand",
)
PARENTS = np.array([-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 10, 12, 13, 10, 15, 16], np.int32)
FEET = FootJoints(left_hip=1, left_knee=2, left_ankle=3, left_toe=4,
                  right_hip=5, right_knee=6, right_ankle=7, right_toe=8)
NAMES: tuple[str, ...] = ("walk", "run", "idle", "jump", "hop_left", "hop_right", "punch",
                          "shuffle", "slow_walk", "jog", "sprint")
"""The built-in clip names, in the order :func:`builtin_clips` returns them."""

# Skeleton (metres). Y up, the character faces +Z, its left is +X.
THIGH, SHIN = 0.44, 0.42
LEG = THIGH + SHIN                     # hip-to-ankle leg length
ANKLE_HEIGHT = 0.08                    # ankle joint above the floor, foot flat
TOE = np.array([0.0, -0.055, 0.13])    # toe joint from the ankle (rigid, flat foot)
TOE_HEIGHT = ANKLE_HEIGHT + TOE[1]     # toe joint above the floor, foot flat: 0.025
HIP = np.array([0.09, -0.07, 0.0])     # left hip joint from the root (x mirrored for right)
SPINE = np.array([0.0, 0.22, 0.0])
NECK = np.array([0.0, 0.30, 0.0])
HEAD = np.array([0.0, 0.14, 0.02])
SHOULDER = np.array([0.17, -0.05, 0.0])  # left shoulder from the neck
UPPER_ARM, FOREARM = 0.28, 0.26
GRAVITY = 9.81

REST_OFFSETS = np.array([
    [0.0, ANKLE_HEIGHT + THIGH + SHIN - HIP[1], 0.0],   # Hips: standing rest height
    HIP, [0.0, -THIGH, 0.0], [0.0, -SHIN, 0.0], TOE,
    HIP * [-1.0, 1.0, 1.0], [0.0, -THIGH, 0.0], [0.0, -SHIN, 0.0], TOE,
    SPINE, NECK, HEAD,
    SHOULDER, [0.0, -UPPER_ARM, 0.0], [0.0, -FOREARM, 0.0],
    SHOULDER * [-1.0, 1.0, 1.0], [0.0, -UPPER_ARM, 0.0], [0.0, -FOREARM, 0.0],
], np.float64)
"""Rest offsets of the built-in skeleton (metres): standing, legs straight, arms hanging."""
REACH = 0.995 * LEG                    # the root is lowered so no leg stretches past this
STRIKE_SPEED = 2.4                     # 3-D foot speed (m/s) when it leaves or meets the floor

_SIDE = np.array([1.0, -1.0])          # x sign of left, right


# --- small curve helpers ----------------------------------------------------------------
def _hermite(s, p0, p1, m0, m1):
    """Cubic Hermite on ``s`` in [0, 1] with end values and end slopes (per unit ``s``)."""
    s2, s3 = s * s, s * s * s
    return (p0 * (2 * s3 - 3 * s2 + 1) + m0 * (s3 - 2 * s2 + s)
            + p1 * (3 * s2 - 2 * s3) + m1 * (s3 - s2))


def _lift(s, duration, speed, peak):
    """Height of a swing: 0 at both ends, leaving/arriving at ``speed``, ``peak`` mid-way.

    With ``c = speed · duration`` the end slope per unit ``s`` and ``u = 4 s (1 - s)``:
    ``peak · (1 - (1 - u)^n)`` with ``n = c / (4 peak)`` when ``c > 4 peak`` (a quick lift
    to a plateau), else ``c s(1-s) + c2 s²(1-s)²`` with ``c2 = 16 (peak - c/4)``; both
    are a single hump with slopes ``±c`` at the ends and ``peak`` at ``s = 1/2``.
    """
    c = speed * duration
    u = 4.0 * s * (1.0 - s)
    if c > 4.0 * peak:
        return peak * (1.0 - (1.0 - u) ** (c / (4.0 * peak)))
    c2 = 16.0 * (peak - c / 4)
    return c * u / 4 + c2 * u * u / 16


def _segments(t, knots):
    """Piecewise cubic Hermite through ``(time, value, slope)`` knots (slopes per second)."""
    out = np.empty_like(t)
    for (t0, y0, v0), (t1, y1, v1) in zip(knots[:-1], knots[1:]):
        m = (t >= t0) & (t <= t1)
        h = t1 - t0
        out[m] = _hermite((t[m] - t0) / h, y0, y1, v0 * h, v1 * h)
    return out


def _periodic_foot(t, *, strike, stance, period, advance, z0, x, peak, vx, vy):
    """World ankle position of one foot of a periodic gait.

    The foot strikes at ``strike + k·period``, stays exactly still for ``stance`` seconds at
    ``(x, ANKLE_HEIGHT, z0 + k·advance)`` and swings to its next place, leaving and
    landing with horizontal speed ``vx`` and vertical speed ``vy``.

    Returns:
      ``float64[F, 3]`` ankle positions and ``bool[F]`` contact.
    """
    rel = t - strike
    k = np.floor(rel / period)
    u = rel - k * period
    swing = period - stance
    contact = u <= stance
    s = np.clip((u - stance) / swing, 0.0, 1.0)
    z_here = z0 + k * advance
    z = np.where(contact, z_here, _hermite(s, z_here, z_here + advance, vx * swing, vx * swing))
    y = ANKLE_HEIGHT + np.where(contact, 0.0, _lift(s, swing, vy, peak) if peak > 0 else 0.0)
    pos = np.stack([np.full_like(t, x), y, z], axis=-1)
    return pos, contact


# --- assembling a skeleton --------------------------------------------------------------
def _rot_y(a):
    """``float64[F, 3, 3]`` rotations about +Y (yaw) by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rot_x(a):
    """``float64[F, 3, 3]`` rotations about +X (pitch: positive leans +Y toward +Z)."""
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _two_bone(root, target, l1, l2, pole):
    """Middle joint of a two-bone chain (knee, elbow) bending toward ``pole``."""
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / dist
    dist = np.minimum(dist, (l1 + l2) * (1 - 1e-9))
    cos_a = np.clip((l1 * l1 + dist * dist - l2 * l2) / (2 * l1 * dist), -1.0, 1.0)
    w = pole - np.sum(pole * u, axis=-1, keepdims=True) * u
    w = w / np.linalg.norm(w, axis=-1, keepdims=True)
    return root + l1 * (cos_a * u + np.sqrt(1 - cos_a * cos_a) * w)


def _reachable_root_height(root, ankles):
    """Caps the root height so both hips reach their ankles (``REACH``)."""
    y = root[:, 1].copy()
    for side in range(2):
        hip_xz = root[:, [0, 2]] + np.array([_SIDE[side] * HIP[0], HIP[2]])
        horiz = np.linalg.norm(hip_xz - ankles[:, side][:, [0, 2]], axis=-1)
        if np.any(horiz >= REACH):
            raise AssertionError("generator: a foot is out of horizontal reach")
        cap = ankles[:, side, 1] + np.sqrt(REACH ** 2 - horiz ** 2) - HIP[1]
        y = np.minimum(y, cap)
    out = root.copy()
    out[:, 1] = y
    return out


def _arm(shoulder, yaw_r, swing, flex, abduct=0.08):
    """Elbow and wrist from a sagittal swing angle and an elbow flexion (radians).

    ``swing`` 0 hangs the arm down, positive raises it forward (+Z); the torso yaw
    rotation ``yaw_r`` turns the whole arm with the chest.
    """
    def direction(a, out):
        v = np.stack([out * np.ones_like(a), -np.cos(a), np.sin(a)], axis=-1)
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        return np.einsum("fij,fj->fi", yaw_r, v)
    elbow = shoulder + UPPER_ARM * direction(swing, abduct)
    wrist = elbow + FOREARM * direction(swing + flex, 0.0)
    return elbow, wrist


def _assemble(root, ankles, *, lean, yaw, arm_swing, arm_flex):
    """World positions ``float64[F, J, 3]`` from the root, the ankles and the arm angles.

    Args:
      root: ``float64[F, 3]`` root (``Hips``) positions.
      ankles: ``float64[F, 2, 3]`` left and right ankle positions.
      lean: ``float64[F]`` forward torso pitch (radians).
      yaw: ``float64[F]`` torso yaw (radians, positive turns the chest to the left).
      arm_swing, arm_flex: ``float64[F, 2]`` left/right shoulder swing and elbow flexion.
    """
    f = root.shape[0]
    p = np.empty((f, len(JOINT_NAMES), 3))
    p[:, 0] = root
    torso = np.einsum("fij,fjk->fik", _rot_y(yaw), _rot_x(lean))
    # The pelvis does not turn (hips at fixed offsets from the root) and the torso leans
    # and turns at the spine joint, so the root's three children are rigid and the clip is
    # exactly a rotation rig (``REST_OFFSETS``).
    p[:, 9] = root + SPINE
    p[:, 10] = p[:, 9] + torso @ NECK
    p[:, 11] = p[:, 10] + torso @ HEAD
    forward = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (f, 3))
    for side, (hip, knee, ankle, toe) in enumerate(((1, 2, 3, 4), (5, 6, 7, 8))):
        p[:, hip] = root + HIP * np.array([_SIDE[side], 1.0, 1.0])
        p[:, ankle] = ankles[:, side]
        p[:, toe] = ankles[:, side] + TOE
        p[:, knee] = _two_bone(p[:, hip], p[:, ankle], THIGH, SHIN, forward)
    yaw_r = _rot_y(yaw)
    for side, (sh, el, wr) in enumerate(((12, 13, 14), (15, 16, 17))):
        p[:, sh] = p[:, 10] + torso @ (SHOULDER * np.array([_SIDE[side], 1.0, 1.0]))
        p[:, el], p[:, wr] = _arm(p[:, sh], yaw_r, arm_swing[:, side], arm_flex[:, side],
                                  abduct=0.08 * _SIDE[side])
    return p


def _mirror(positions, contacts):
    """Left-right mirror (x negated, joints and feet swapped)."""
    perm = np.arange(len(JOINT_NAMES))
    for a, b in ((1, 5), (2, 6), (3, 7), (4, 8), (12, 15), (13, 16), (14, 17)):
        perm[a], perm[b] = b, a
    p = positions[:, perm] * np.array([-1.0, 1.0, 1.0])
    return p, contacts[:, ::-1]


# --- the motions ------------------------------------------------------------------------
def _frames(seconds, fps):
    return max(1, int(round(seconds * fps)))


def _gait(fps, *, walking, cycle, speed, extra, peak, vx, vy, y_mid, bob, lean,
          arm_amp, arm_flex, sway):
    """Walk or run: two feet alternating, the right foot striking half a frame after frame 0.

    Each half cycle is ``extra`` seconds of double support (walk) or flight (run) and the
    rest on one foot.
    """
    dt = 1.0 / fps
    half = _frames(cycle / 2, fps)
    n_extra = _frames(extra, fps)
    n_support = half - n_extra
    n = 2 * half
    period = n * dt
    t = np.arange(n) * dt
    stance = (half + n_extra) * dt if walking else n_support * dt
    strikes = (0.5 * dt, 0.5 * dt + half * dt)  # right, left
    advance = speed * period
    feet, contacts = [], []
    for side in (0, 1):  # left, right
        strike = strikes[1] if side == 0 else strikes[0]
        z0 = speed * (strike + stance / 2)  # the root passes over the foot mid-stance
        pos, c = _periodic_foot(t, strike=strike, stance=stance, period=period,
                                advance=advance, z0=z0, x=_SIDE[side] * 0.1, peak=peak,
                                vx=vx, vy=vy)
        feet.append(pos)
        contacts.append(c)
    ankles = np.stack(feet, axis=1)
    mid_r = strikes[0] + stance / 2
    w = 2 * np.pi / period
    root = np.stack([
        -sway * np.cos(w * (t - mid_r)),
        # Walking vaults over a stiff leg (highest mid-stance); running compresses the
        # stance leg (lowest mid-stance, highest in flight).
        y_mid - bob * (1 - np.cos(2 * w * (t - mid_r))) / 2 if walking
        else y_mid - bob * (1 + np.cos(2 * w * (t - mid_r))) / 2,
        speed * t,
    ], axis=-1)
    root = _reachable_root_height(root, ankles)
    swing_l = arm_amp * np.cos(w * (t - strikes[0]))
    arm_swing = np.stack([swing_l, -swing_l], axis=-1)
    flex = np.full((n, 2), arm_flex)
    # The chest turns against the pelvis' stride: right shoulder forward with the left leg.
    p = _assemble(root, ankles, lean=np.full(n, lean), yaw=-0.2 * swing_l,
                  arm_swing=arm_swing, arm_flex=flex)
    ext = n_extra * dt
    sup = n_support * dt
    if walking:
        phases = [Phase.DS, Phase.RS, Phase.DS, Phase.LS]
        durations = [ext, sup, ext, sup]
    else:
        phases = [Phase.RS, Phase.FL, Phase.LS, Phase.FL]
        durations = [sup, ext, sup, ext]
    return p, np.stack(contacts, axis=-1), phases, durations, 0.5 * dt


def _strike(angle):
    """Horizontal and vertical parts of ``STRIKE_SPEED`` at ``angle`` radians above horizontal."""
    return dict(vx=STRIKE_SPEED * math.cos(angle), vy=STRIKE_SPEED * math.sin(angle))


def _walk(fps):
    return _gait(fps, walking=True, cycle=1.1, speed=1.3, extra=0.11, peak=0.08, **_strike(1.3),
                 y_mid=0.955, bob=0.075, lean=0.05, arm_amp=0.3, arm_flex=0.3, sway=0.02)


def _run(fps):
    return _gait(fps, walking=False, cycle=0.7, speed=3.0, extra=0.1, peak=0.18, **_strike(1.2),
                 y_mid=0.94, bob=0.07, lean=0.14, arm_amp=0.6, arm_flex=1.45, sway=0.01)


def _shuffle(fps):
    # Short quick steps with long double support: the swing is short (0.3 s) so the foot
    # is never slow while it is off the floor, however little it is lifted.
    return _gait(fps, walking=True, cycle=1.2, speed=0.35, extra=0.3, peak=0.05, **_strike(0.85),
                 y_mid=0.975, bob=0.01, lean=0.02, arm_amp=0.06, arm_flex=0.25, sway=0.015)


def _slow_walk(fps):
    return _gait(fps, walking=True, cycle=1.3, speed=0.7, extra=0.2, peak=0.06, **_strike(1.1),
                 y_mid=0.97, bob=0.03, lean=0.03, arm_amp=0.15, arm_flex=0.25, sway=0.02)


def _jog(fps):
    return _gait(fps, walking=False, cycle=0.8, speed=2.0, extra=0.06, peak=0.12, **_strike(1.2),
                 y_mid=0.95, bob=0.05, lean=0.09, arm_amp=0.45, arm_flex=1.3, sway=0.012)


def _sprint(fps):
    return _gait(fps, walking=False, cycle=0.6, speed=4.5, extra=0.1, peak=0.22, **_strike(1.2),
                 y_mid=0.92, bob=0.07, lean=0.22, arm_amp=0.8, arm_flex=1.5, sway=0.008)


def _hop_left(fps):
    dt = 1.0 / fps
    n = _frames(0.6, fps)
    n_stance = _frames(0.367, fps)
    n_flight = n - n_stance
    period, stance, flight = n * dt, n_stance * dt, n_flight * dt
    t = np.arange(n) * dt
    strike = 0.5 * dt
    advance = 0.3                      # metres per hop (0.5 m/s)
    speed = advance / period
    # The foot leaves and lands vertically; in the air it also travels forward, so it never
    # hangs still near the floor (which the contact rule would take for a contact).
    left, c_left = _periodic_foot(t, strike=strike, stance=stance, period=period,
                                  advance=advance, z0=speed * (strike + stance / 2), x=0.1,
                                  peak=0.1, vx=0.0, vy=STRIKE_SPEED)
    # Root: ballistic in flight, a parabolic dip (C1 with the flight) in stance.
    v0 = GRAVITY * flight / 2
    y_to = 0.95
    u = np.mod(t - strike, period)
    tau = u - stance
    y = np.where(u <= stance, y_to - v0 * u * (1 - u / stance),
                 y_to + v0 * tau - GRAVITY * tau * tau / 2)
    root = np.stack([np.full(n, 0.06), y, speed * t], axis=-1)
    right = np.stack([np.full(n, -0.1), y - 0.47, speed * t - 0.25], axis=-1)
    ankles = np.stack([left, right], axis=1)
    root = _reachable_root_height(root, ankles)
    ankles[:, 1, 1] = root[:, 1] - 0.47  # the held foot follows the (capped) root
    bounce = np.sin(2 * np.pi * u / period)
    arm_swing = np.stack([0.35 + 0.15 * bounce, 0.35 + 0.15 * bounce], axis=-1)
    p = _assemble(root, ankles, lean=np.full(n, 0.08), yaw=np.zeros(n),
                  arm_swing=arm_swing, arm_flex=np.full((n, 2), 1.2))
    contacts = np.stack([c_left, np.zeros(n, bool)], axis=-1)
    return p, contacts, [Phase.LS, Phase.FL], [stance, flight], strike


def _hop_right(fps):
    p, c, _, durations, tau0 = _hop_left(fps)
    p, c = _mirror(p, c)
    return p, c, [Phase.RS, Phase.FL], durations, tau0


def _jump(fps):
    """A standing two-footed jump 0.3 m forward: crouch, take off, fly 0.3 s, land, stand."""
    dt = 1.0 / fps
    last = _frames(1.0, fps)           # frames 0..last, non-cyclic span last·dt
    a1 = _frames(0.4, fps)             # first airborne frame
    a2 = a1 + _frames(0.3, fps)        # first landed frame
    t = np.arange(last + 1) * dt
    t1, t2 = (a1 - 0.5) * dt, (a2 - 0.5) * dt
    flight = t2 - t1
    distance = 0.3
    vz = distance / flight
    v0 = GRAVITY * flight / 2
    stand, crouch, y_to, land = 0.985, 0.80, 0.97, 0.83
    z_to = 0.03
    air = (t > t1) & (t < t2)
    pre, post = t <= t1, t >= t2
    tau = t - t1
    y = y_to + v0 * tau - GRAVITY * tau * tau / 2
    y[pre] = _segments(t[pre], [(0.0, stand, 0.0), (0.1, stand, 0.0), (t1 - 0.13, crouch, 0.0),
                                (t1, y_to, v0)])
    t_low = min(t2 + 0.13, t[-1] - 0.05)
    y[post] = _segments(t[post], [(t2, y_to, -v0), (t_low, land, 0.0), (t[-1], stand, 0.0)])
    z = z_to + vz * tau
    z[pre] = _segments(t[pre], [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (t1 - 0.13, -0.04, 0.0),
                                (t1, z_to, vz)])
    z[post] = _segments(t[post], [(t2, z_to + distance, vz), (t_low, z_to + distance + 0.07, 0.0),
                                  (t[-1], distance, 0.0)])
    s = np.clip((t - t1) / flight, 0.0, 1.0)
    h = np.where(air, _lift(s, flight, STRIKE_SPEED, 0.15), 0.0)
    fz = np.where(air, _hermite(s, 0.0, distance, 0.0, 0.0), np.where(post, distance, 0.0))
    ankles = np.stack([np.stack([np.full_like(t, _SIDE[i] * 0.11), ANKLE_HEIGHT + h, fz], -1)
                       for i in (0, 1)], axis=1)
    root = np.stack([np.zeros_like(t), y, z], axis=-1)
    root = _reachable_root_height(root, ankles)
    depth = (stand - root[:, 1]) / (stand - crouch)
    swing = np.where(t < t1, -0.6 * depth, 0.9 * np.clip((t - t1) / 0.15, 0, 1))
    swing = np.where(t >= t2, 0.9 - 1.0 * np.clip((t - t2) / 0.3, 0, 1), swing)
    arm_swing = np.stack([swing, swing], axis=-1)
    p = _assemble(root, ankles, lean=0.1 + 0.35 * np.clip(depth, 0, 1), yaw=np.zeros_like(t),
                  arm_swing=arm_swing, arm_flex=np.full((t.size, 2), 0.3))
    contacts = np.stack([~air, ~air], axis=-1)
    return p, contacts, [Phase.DS, Phase.FL, Phase.DS], [t1, flight, t[-1] - t2], 0.0


def _idle(fps):
    dt = 1.0 / fps
    n = _frames(2.0, fps)
    t = np.arange(n) * dt
    w = 2 * np.pi / (n * dt)
    root = np.stack([0.012 * np.sin(w * t), 0.985 - 0.004 * (1 - np.cos(2 * w * t)) / 2,
                     0.005 * np.sin(w * t + 1.0)], axis=-1)
    ankles = np.stack([np.broadcast_to([_SIDE[i] * 0.11, ANKLE_HEIGHT, 0.0], (n, 3))
                       for i in (0, 1)], axis=1).copy()
    root = _reachable_root_height(root, ankles)
    breathe = 0.03 * np.sin(2 * w * t)
    arm_swing = np.stack([0.05 + breathe, 0.05 - breathe], axis=-1)
    p = _assemble(root, ankles, lean=np.full(n, 0.02), yaw=0.03 * np.sin(w * t),
                  arm_swing=arm_swing, arm_flex=np.full((n, 2), 0.2))
    return p, np.ones((n, 2), bool), [Phase.DS], [n * dt], 0.0


def _punch(fps):
    dt = 1.0 / fps
    last = _frames(1.2, fps)
    t = np.arange(last + 1) * dt
    # 0 at guard, 1 fully extended: out from 0.25 s to 0.5 s, back by 0.9 s.
    ext = np.where(t < 0.5, np.clip((t - 0.25) / 0.25, 0, 1), np.clip((0.9 - t) / 0.4, 0, 1))
    ext = ext * ext * (3 - 2 * ext)
    ankles = np.stack([np.broadcast_to([0.13, ANKLE_HEIGHT, 0.15], (t.size, 3)),
                       np.broadcast_to([-0.13, ANKLE_HEIGHT, -0.15], (t.size, 3))], axis=1).copy()
    root = np.stack([-0.02 * ext, 0.93 - 0.015 * ext, 0.06 * ext], axis=-1)
    root = _reachable_root_height(root, ankles)
    guard_swing, guard_flex = 0.6, 1.9
    arm_swing = np.stack([np.full_like(t, guard_swing),
                          guard_swing + (1.5 - guard_swing) * ext], axis=-1)
    arm_flex = np.stack([np.full_like(t, guard_flex), guard_flex * (1 - ext) + 0.05 * ext], axis=-1)
    p = _assemble(root, ankles, lean=0.08 + 0.06 * ext, yaw=-0.15 + 0.45 * ext,
                  arm_swing=arm_swing, arm_flex=arm_flex)
    return p, np.ones((t.size, 2), bool), [Phase.DS], [t[-1]], 0.0


_BUILDERS = {"walk": (_walk, True), "run": (_run, True), "idle": (_idle, True),
             "jump": (_jump, False), "hop_left": (_hop_left, True),
             "hop_right": (_hop_right, True), "punch": (_punch, False),
             "shuffle": (_shuffle, True), "slow_walk": (_slow_walk, True), "jog": (_jog, True),
             "sprint": (_sprint, True)}


def _check_fps(fps):
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        raise TypeError(f"fps: expected a number, got {fps!r}")
    fps = float(fps)
    if not (math.isfinite(fps) and 10.0 <= fps <= 1000.0):
        raise ValueError(f"fps: {fps!r} must be finite and in [10, 1000]")
    return fps


@functools.lru_cache(maxsize=8)
def _generate_all(fps: float):
    out = {}
    for name in NAMES:
        build, cyclic = _BUILDERS[name]
        p, contacts, phases, durations, tau0 = build(fps)
        positions = p.astype(np.float32)
        positions.setflags(write=False)
        contacts = np.ascontiguousarray(contacts, dtype=bool)
        contacts.setflags(write=False)
        parents = PARENTS.copy()
        parents.setflags(write=False)
        rotations = local_rotations_from_positions(p, PARENTS, REST_OFFSETS)
        rotations.setflags(write=False)
        offsets = REST_OFFSETS.astype(np.float32)
        offsets.setflags(write=False)
        motion = Motion(name=name, joint_names=JOINT_NAMES, parents=parents,
                        positions=positions, fps=fps, feet=FEET, source="crowdsync builtin",
                        rotations=rotations, offsets=offsets)
        out[name] = (motion, contacts, np.asarray(phases, np.int8),
                     np.asarray(durations, np.float64), float(tau0), cyclic)
    return out


def builtin_motions(fps: float = 60) -> dict[str, Motion]:
    """The built-in motions, generated at ``fps`` (deterministic; cached, read-only arrays).

    Args:
      fps: frame rate, in [10, 1000]. Phase durations are whole numbers of frames, so they
        differ slightly between frame rates (a 0.11 s double support is 7 frames at 60 fps).

    Returns:
      ``{name: Motion}`` for the names in :data:`NAMES`: world positions ``float32[F, 18, 3]``
      in metres, Y up, facing +Z, joints named in the mb2 convention.
    """
    return {k: v[0] for k, v in _generate_all(_check_fps(fps)).items()}


def builtin_contacts(fps: float = 60) -> dict[str, np.ndarray]:
    """The generator's exact per-frame foot contacts, ``bool[F, 2]`` (left, right) per name.

    These are the ground truth the generator was built from: a foot is in contact exactly
    on the frames where it is planted (and there it does not move at all).
    """
    return {k: v[1] for k, v in _generate_all(_check_fps(fps)).items()}


def builtin_clips(fps: float = 60) -> list[Clip]:
    """The built-in clips, with the generator's exact phases, durations and ``tau0``.

    Cyclic clips start their sequence half a frame after frame 0 (``tau0 = 0.5 / fps``:
    the first event); non-cyclic ones at 0. ``poses`` is the
    :class:`~crowdsync.motion._skeleton.NormalizedMotion` of the generated motion.

    Returns:
      the clips in the order of :data:`NAMES`.
    """
    clips = []
    for name, (motion, _, phases, durations, tau0, cyclic) in _generate_all(_check_fps(fps)).items():
        clips.append(Clip(name, phases, durations, cyclic, tau0, normalize(motion), motion.fps))
    return clips


def builtin_library(capacity: int = 16, *, fps: float = 60) -> ClipLibrary:
    """A :class:`~crowdsync.ClipLibrary` of the built-in clips with ``neutral="idle"``.

    Args:
      capacity: room for clips (at least the 11 built-in ones), so that more can be added
        with :meth:`ClipLibrary.add` without changing any shape.
      fps: frame rate of the generated poses.
    """
    return ClipLibrary(builtin_clips(fps), capacity=capacity, neutral="idle")

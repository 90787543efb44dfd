"""Foot-skating metrics (crowdsync.pose._metrics)."""

import numpy as np
import pytest

from crowdsync.motion import FootJoints
from crowdsync.motion._generate import builtin_motions
from crowdsync.pose import _metrics as mt

# A hand-computed case at 20 fps (so no resampling), two feet, 8 frames = 7 intervals.
# Foot A: heights 1 2 3 4 6 1 2 3 cm; per-interval speeds 1 1 1 .2 0 .6 1 m/s.
# Foot B: on the floor throughout; still, then 2 m/s over the last two intervals.
H_A = [0.01, 0.02, 0.03, 0.04, 0.06, 0.01, 0.02, 0.03]
V_A = [1.0, 1.0, 1.0, 0.2, 0.0, 0.6, 1.0]
H_B = [0.01] * 8
V_B = [0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 2.0]
# By hand:
#   5-interval means (zeros outside, /5): A = .6 .64 .64 .56 .56 .36 .32,
#                                         B = 0 0 0 .4 .8 .8 .8
#   contact (both frames below 5 cm):     A = 1 1 1 0 0 1 1,  B = all
#   skating (contact, v > .5, mean > .5): A = 1 1 1 0 0 0 0,  B = 0 0 0 0 0 1 1
#   either foot: 1 1 1 0 0 1 1 -> ratio 5/7 (foot A alone: 3/7)
#   sliding: A's contact speeds 1 1 1 .6 1 (sum 4.6), B's 0 0 0 0 0 2 2 (sum 4),
#            over 12 contact pairs: 8.6 / 12 m/s = 71.67 cm/s (A alone: 92 cm/s)
RATIO, RATIO_A = 5 / 7, 3 / 7
SLIDE, SLIDE_A = 100 * 8.6 / 12, 92.0
SKATING = [1, 1, 1, 0, 0, 1, 1]


def _foot(heights, speeds, fps=20.0, axis=2):
    x = np.concatenate([[0.0], np.cumsum(np.asarray(speeds) / fps)])
    p = np.zeros((len(heights), 3))
    p[:, axis] = x
    p[:, 1] = heights
    return p


def _case():
    return np.stack([_foot(H_A, V_A), _foot(H_B, V_B, axis=0)], axis=1)  # [8, 2, 3]


def _upsample(p, factor):
    """Linear interpolation to ``factor`` times the frame rate."""
    f = p.shape[0]
    t = np.arange((f - 1) * factor + 1) / factor
    i = np.minimum(np.floor(t).astype(int), f - 2)
    a = (t - i)[:, None, None]
    return p[i] * (1 - a) + p[i + 1] * a


def test_hand_computed_case():
    p = _case()
    r = mt.skating_ratio(p, 20.0, [0, 1], floor=0.0)
    assert r.ratio == pytest.approx(RATIO)
    assert r.skating.astype(int).tolist() == SKATING
    assert r.fps == 20.0 and r.datum == "given floor" and r.floor == 0.0
    s = mt.sliding_speed(p, 20.0, [0, 1], floor=0.0)
    assert s.speed == pytest.approx(SLIDE) and s.contact == 12 and s.fps == 20.0
    assert mt.skating_ratio(p, 20.0, [0], floor=0.0).ratio == pytest.approx(RATIO_A)
    assert mt.sliding_speed(p, 20.0, [0], floor=0.0).speed == pytest.approx(SLIDE_A)


@pytest.mark.parametrize("factor", [3, 6])
def test_resampling_to_20_fps(factor):
    """At 60 or 120 fps the metric sees the same 20 fps samples."""
    p = _upsample(_case(), factor)
    r = mt.skating_ratio(p, 20.0 * factor, [0, 1], floor=0.0)
    assert r.ratio == pytest.approx(RATIO) and r.fps == 20.0
    assert mt.sliding_speed(p, 20.0 * factor, [0, 1], floor=0.0).speed == pytest.approx(SLIDE)


def test_non_integer_rate_interpolates():
    # A foot gliding at a constant 1 m/s on the floor, sampled at 50 fps: every interval
    # at 20 fps is still 1 m/s; the window mean at the clip ends sees the zero padding.
    t = np.arange(51) / 50.0
    p = np.stack([t, np.full_like(t, 0.01), np.zeros_like(t)], -1)[:, None, :]
    r = mt.skating_ratio(p, 50.0, [0])
    assert r.skating.shape == (20,)
    assert r.ratio == 1.0  # edge means are 3/5 and 4/5 of 1 m/s, still above 0.5
    s = mt.sliding_speed(p, 50.0, [0])
    assert s.speed == pytest.approx(100.0)
    slow = p * np.array([0.6, 1.0, 1.0])
    r = mt.skating_ratio(slow, 50.0, [0])
    assert r.skating.astype(int).tolist() == [0, 0] + [1] * 16 + [0, 0]  # edge means .36, .48


def test_floor_datum():
    p = _case()
    lifted = p + np.array([0.0, 1.0, 0.0])
    r = mt.skating_ratio(lifted, 20.0, [0, 1])
    assert r.datum == "lowest foot height" and r.floor == pytest.approx(1.01)
    assert r.ratio == pytest.approx(RATIO)
    assert mt.skating_ratio(lifted, 20.0, [0, 1], floor=1.0).ratio == pytest.approx(RATIO)
    assert mt.skating_ratio(lifted, 20.0, [0, 1], floor=0.0).ratio == 0.0  # all a metre up
    s = mt.sliding_speed(lifted, 20.0, [0, 1], floor=0.0)
    assert s.contact == 0 and np.isnan(s.speed)


def test_up_axis():
    p = _case()[..., [0, 2, 1]]  # Z up
    assert mt.skating_ratio(p, 20.0, [0, 1], up_axis=2, floor=0.0).ratio == pytest.approx(RATIO)


def test_batched_over_characters():
    p = _case()
    batch = np.stack([p, p * np.array([1.0, 0.0, 1.0]), _upsample(p, 1)[::-1]])  # [3, 8, 2, 3]
    r = mt.skating_ratio(batch, 20.0, [0, 1], floor=0.0)
    s = mt.sliding_speed(batch, 20.0, [0, 1], floor=np.zeros(3))
    assert r.ratio.shape == (3,) and r.skating.shape == (3, 7) and s.speed.shape == (3,)
    for i in range(3):
        assert r.ratio[i] == pytest.approx(mt.skating_ratio(batch[i], 20.0, [0, 1], floor=0.0).ratio)
        assert s.speed[i] == pytest.approx(mt.sliding_speed(batch[i], 20.0, [0, 1], floor=0.0).speed)
    grid = np.stack([batch, batch])  # [2, 3, ...]
    assert mt.skating_ratio(grid, 20.0, [0, 1], floor=0.0).ratio.shape == (2, 3)


def test_foot_joints_measure_the_toes():
    m = builtin_motions(60)["walk"]
    a = mt.skating_ratio(m.positions, m.fps, m.feet, floor=0.0)
    b = mt.skating_ratio(m.positions, m.fps, [m.feet.left_toe, m.feet.right_toe], floor=0.0)
    assert a.ratio == b.ratio
    no_toes = FootJoints(1, 2, 3, -1, 5, 6, 7, -1)
    c = mt.skating_ratio(m.positions, m.fps, no_toes, floor=0.0)
    d = mt.skating_ratio(m.positions, m.fps, [3, 7], floor=0.0)
    assert c.ratio == d.ratio


def test_builtin_clips_do_not_slide():
    """Planted feet are exactly still: nothing slides while in contact."""
    for name, m in builtin_motions(60).items():
        s = mt.sliding_speed(m.positions, m.fps, m.feet, floor=0.0)
        r = mt.skating_ratio(m.positions, m.fps, m.feet, floor=0.0)
        assert r.ratio == 0.0, name
        if name in ("idle", "punch"):
            assert s.speed == pytest.approx(0.0, abs=1e-4), name
        assert s.speed < 10.0, name  # only intervals straddling a lift-off or landing move


def test_sliding_feet_are_caught():
    m = builtin_motions(60)["idle"]
    p = np.array(m.positions, np.float64)
    t = np.arange(m.num_frames) / m.fps
    p[:, [3, 4], 0] += 0.8 * t[:, None]  # the left foot glides sideways at 0.8 m/s
    r = mt.skating_ratio(p, m.fps, m.feet, floor=0.0)
    n = r.skating.size
    # Only the first and last intervals escape: their window means are 3/5 of 0.8 m/s.
    assert r.skating.tolist() == [False] + [True] * (n - 2) + [False]
    assert r.ratio == pytest.approx((n - 2) / n)
    s = mt.sliding_speed(p, m.fps, m.feet, floor=0.0)
    assert s.speed == pytest.approx(40.0)  # half the (interval, foot) pairs at 80 cm/s


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(positions=np.zeros((8, 2))), ValueError, "positions"),
    (dict(positions=np.full((8, 2, 3), np.nan)), ValueError, "non-finite"),
    (dict(positions=np.zeros((1, 2, 3))), ValueError, "fewer than 2"),
    (dict(fps=0.0), ValueError, "fps"),
    (dict(feet=[0, 5]), ValueError, "feet"),
    (dict(feet=[]), TypeError, "feet"),
    (dict(feet="toes"), TypeError, "feet"),
    (dict(up_axis=3), ValueError, "up_axis"),
    (dict(floor=float("inf")), ValueError, "floor"),
    (dict(floor=np.zeros(4)), ValueError, "floor"),
    (dict(rate=-20.0), ValueError, "rate"),
])
@pytest.mark.parametrize("fn", [mt.skating_ratio, mt.sliding_speed])
def test_errors(fn, kwargs, error, match):
    args = dict(positions=_case(), fps=20.0, feet=[0, 1])
    args.update(kwargs)
    with pytest.raises(error, match=match):
        fn(args.pop("positions"), args.pop("fps"), args.pop("feet"), **args)

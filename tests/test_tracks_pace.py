"""Feet that keep pace: the strides' advance against hand-made references, the windowed share,
and play_tracks' pace on the shipped sample crowd and on runners up to and past the clips' speeds."""

import numpy as np
import pytest

import crowdsync as cs
from crowdsync.tracks import stride_advance, stride_share

DT = 0.04


def _line(speeds, frames, *, alive=None, wiggle=0.0):
    """Tracks of agents walking +x at constant speeds (``wiggle`` m of frame-to-frame zigzag in z)."""
    n = len(speeds)
    t = np.arange(frames) * DT
    x = np.asarray(speeds)[None, :] * t[:, None]
    z = wiggle * (np.arange(frames) % 2)[:, None] * np.ones(n)
    alive = np.ones((frames, n), bool) if alive is None else alive
    return cs.tracks.Tracks(agent=np.arange(n), time=t, position=np.stack([x, z], -1), heading=np.full((frames, n), np.nan),
                            alive=alive, dt=DT)


def test_stride_advance_is_speed_times_rate_times_time():
    # One clip (speed 0.9 leg lengths/s, cycle 1.1 s) played at rate 1.3 by a 0.8 m character, the
    # clock wrapping round the cycle: it advances 0.9 x 0.8 x 1.3 x dt per frame, except frame 0.
    f = 60
    tau = np.mod(1.3 * DT * np.arange(f), 1.1)
    frames = type("F", (), dict(clip=np.zeros((f, 1, 2), np.int32) + np.array([0, -1]),
                                motion_time=np.stack([tau, np.zeros(f)], -1)[:, None],
                                weight=np.tile([1.0, 0.0], (f, 1, 1))))()
    adv = stride_advance(frames, clip_speed=[0.9], clip_cycle=[1.1], scale=[0.8])
    assert adv[0, 0] == 0.0
    np.testing.assert_allclose(adv[1:, 0], 0.9 * 0.8 * 1.3 * DT, rtol=1e-9)


def test_stride_share_counts_moving_windows_and_ignores_jitter():
    f = 200
    tracks = _line([1.3, 1.3, 1.3, 0.1], f, wiggle=0.02)
    adv = np.zeros((f, 4))
    adv[1:] = np.array([1.3, 0.85 * 1.3, 1.3, 0.1]) * DT      # the second agent's strides 15 % short
    r = stride_share(tracks, adv)
    w = 50                                                      # 2 s of 0.04 s frames
    assert r["windows"] == 3 * (f - w)                          # the 0.1 m/s agent never moves enough
    assert r["share"] == pytest.approx(2 / 3) and r["short"] == pytest.approx(1 / 3) and r["long"] == 0.0
    assert set(r["by_speed"]) == {"0.7-1.6"}
    # A window counts only where the agent is present throughout it.
    alive = np.ones((f, 1), bool)
    alive[:30] = False
    part = stride_share(_line([1.3], f, alive=alive), np.where(alive, 1.3 * DT, 0.0))
    assert part["windows"] == f - 30 - w and part["share"] == 1.0
    with pytest.raises(ValueError, match=r"advance: expected shape \(200, 4\)"):
        stride_share(tracks, adv[:, :2])


@pytest.fixture(scope="module")
def sample_plays():
    tracks = cs.tracks.read_tracks(cs.samples.path("tracks"))
    return tracks, {pace: cs.tracks.play_tracks(tracks, pace=pace) for pace in (False, True)}


def _share(tracks, play):
    ctl = play.controller
    return stride_share(tracks, stride_advance(play.frames, ctl.clip_speed, ctl.clip_cycle, play.scale))


def test_pace_keeps_the_sample_crowds_strides_with_their_tracks(sample_plays):
    tracks, plays = sample_plays
    before, after = _share(tracks, plays[False]), _share(tracks, plays[True])
    assert after["windows"] == before["windows"] > 300
    assert after["share"] >= 0.9
    assert before["share"] < 0.8                   # the controller's lagging speeds alone
    # Pacing keeps the facing plan: no character turns more than 30 degrees in one frame.
    h = plays[True].heading
    both = tracks.alive[1:] & tracks.alive[:-1]
    turn = np.abs(np.mod(np.diff(h, axis=0) + np.pi, 2 * np.pi) - np.pi)
    assert np.degrees(turn[both]).max() < 30.0


def test_runners_past_the_clips_speeds():
    # Runners at 6 m/s (past the sprint's 4.5 m/s at rate 1.25: the rate goes above the band) keep
    # pace; at 10 m/s (past the sprint at the top rate 2, 9 m/s) the strides fall ~10 % short.
    f = 250
    tracks = _line([1.3, 6.0, 10.0], f)
    play = cs.tracks.play_tracks(tracks)
    ctl = play.controller
    adv = stride_advance(play.frames, ctl.clip_speed, ctl.clip_cycle, play.scale)
    per = [stride_share(tracks._replace(position=tracks.position[:, [i]], heading=tracks.heading[:, [i]],
                                        alive=tracks.alive[:, [i]], agent=tracks.agent[[i]]), adv[:, [i]])
           for i in range(3)]
    assert per[0]["share"] >= 0.9 and per[1]["share"] >= 0.9
    top = ctl.root_speeds["sprint"][0] * ctl.rate_range[1]
    assert top == pytest.approx(9.0, rel=0.05)
    late = slice(f // 2, None)                                  # once settled at the top rate
    assert np.all(play.frames.rate[late, 2] == pytest.approx(ctl.rate_range[1]))
    np.testing.assert_allclose(adv[late, 2].mean() / DT, top, rtol=0.02)

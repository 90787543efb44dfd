"""crowdsync.plot: what each figure draws, checked against the data it was given."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync import plot as cp  # noqa: E402


@pytest.fixture(scope="module")
def timeline():
    """The paper's Figure 8 case (the hop wins: the walk holds), a jump that waits for a
    boundary and a start into a busy slot (dropped)."""
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    hop = cs.make_clip("hop", ["FL", "LS"], [0.25, 0.25], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    jump = cs.make_clip("jump", ["DS", "FL", "DS"], [0.3, 0.4, 0.3], cyclic=False)
    # (the property tests' library shapes, tests/strategies.py: test_synchronize.py compiled this scan)
    lib = cs.ClipLibrary([idle, walk, hop, jump], neutral="idle", capacity=6, max_length=12)
    sched = [cs.Start(0.0, 0, "walk", priority=1.0, fade_in=0.0),
             cs.Start(0.55, 1, "hop", priority=2.0, fade_in=0.0),
             cs.Start(1.3, 2, "jump", priority=3.0, fade_in=0.1),
             cs.Start(1.4, 0, "hop")]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=60, window=2)
    assert tl.step_held.any() and tl.commands[2].delay > 0 and tl.commands[3].dropped
    return lib, tl


def _colors(fig):
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].reshape(-1, 3)
    return len(np.unique(img, axis=0))


def test_timeline_draws_every_step_of_every_slot(timeline):
    lib, tl = timeline
    fig = cp.plot_timeline(tl)
    ax = fig.axes[0]
    boxes = [p for p in ax.patches if isinstance(p, Rectangle)]
    present = int((tl.step_clip >= 0).sum())
    assert len(boxes) == present + tl.num_steps          # one per (step, slot) + combined row
    hatched = [p for p in boxes if p.get_hatch() == "//"]
    assert len(hatched) == int((tl.step_held & ~tl.step_released).sum())
    # Box colours are the phases shown, step by step.
    want = sorted(cp.PHASE_COLORS[int(p)] for p in tl.step_phase[tl.step_clip >= 0]) + \
        sorted(cp.PHASE_COLORS[int(p)] for p in tl.step_support)
    got = [matplotlib.colors.to_hex(p.get_facecolor()) for p in boxes]
    assert sorted(got[:present]) == sorted(want[:present])
    assert sorted(got[present:]) == sorted(want[present:])
    # The delayed jump is an arrow from its request to its join; the dropped start a cross.
    arrows = [c for c in ax.get_children() if isinstance(c, matplotlib.text.Annotation)]
    r = tl.commands[2]
    assert any(abs(a.xy[0] - r.join_time) < 1e-9 and abs(a.xyann[0] - r.command.t) < 1e-9 for a in arrows)
    crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    assert len(crosses) == 1 and crosses[0].get_xdata()[0] == pytest.approx(1.4)
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == ["slot 0: walk", "slot 1: hop", "slot 2: jump", "support (crowdsync)"]
    assert _colors(fig) > 50
    plt.close(fig)


def test_timeline_compare_rows_show_another_methods_support(timeline):
    """A compare row draws one box per run of equal phases, ERR in red and in the legend."""
    lib, tl = timeline
    f = len(tl.frame_time)
    naive = np.zeros(f, np.int64)
    naive[30:45] = int(cs.Phase.ERR)
    naive[45:90] = int(cs.Phase.LS)
    fig = cp.plot_timeline(tl, compare={"naive crossfade": naive})
    ax = fig.axes[0]
    boxes = [p for p in ax.patches if isinstance(p, Rectangle)]
    present = int((tl.step_clip >= 0).sum())
    assert len(boxes) == present + tl.num_steps + 4          # DS, ERR, LS, DS runs
    row = sorted((b for b in boxes if b.get_y() == pytest.approx(0.1)), key=lambda b: b.get_x())
    assert [matplotlib.colors.to_hex(b.get_facecolor()) for b in row] == [
        cp.PHASE_COLORS[0], cp.PHASE_COLORS[int(cs.Phase.ERR)], cp.PHASE_COLORS[int(cs.Phase.LS)],
        cp.PHASE_COLORS[0]]
    # The ERR run spans frames 30..44: from the start of frame 30 to the time of frame 44.
    assert row[1].get_x() == pytest.approx(tl.frame_time[30] - 1 / 60)
    assert row[1].get_x() + row[1].get_width() == pytest.approx(tl.frame_time[44])
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels[-2:] == ["support (crowdsync)", "support (naive crossfade)"]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("ERR") for t in legend)
    plt.close(fig)
    with pytest.raises(ValueError, match="compare"):
        cp.plot_timeline(tl, compare={"naive": naive[:-1]})


def test_timeline_draws_into_a_given_axes(timeline):
    fig, (a, b) = plt.subplots(2, 1)
    out = cp.plot_timeline(timeline[1], ax=b, title="mine")
    assert out is fig and b.get_title() == "mine" and not a.patches
    plt.close(fig)
    with pytest.raises(TypeError, match="timeline"):
        cp.plot_timeline("not a timeline")


def test_warp_passes_through_its_knots(timeline):
    lib, tl = timeline
    fig = cp.plot_warp(tl, 1, library=lib)
    ax = fig.axes[0]
    solid = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    dots = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert len(solid) == 1 and len(dots) == 1        # one action in slot 1: the hop
    t, tau = (np.asarray(x, float) for x in solid[0].get_data())
    kt, kv = (np.asarray(x, float) for x in dots[0].get_data())
    assert kt.size == int((tl.step_clip[:, 1] == 2).sum())
    assert np.all(np.diff(tau) > 0)                     # unwrapped and monotone
    # The smoothed warp is exact at its knots (to a frame of interpolation).
    inside = (kt >= t[0]) & (kt <= t[-1])
    np.testing.assert_allclose(np.interp(kt[inside], t, tau), kv[inside], atol=1.2 / 60)
    plt.close(fig)
    # Without the library the cycle is estimated from the frames around each wrap.
    fig2 = cp.plot_warp(tl, 1)
    tau2 = [ln for ln in fig2.axes[0].get_lines() if ln.get_linestyle() == "-"][0].get_ydata()
    np.testing.assert_allclose(tau2, tau, atol=1e-3)
    plt.close(fig2)


def test_warp_legend_names_every_curve_and_the_speed_panel_is_the_slope(timeline):
    lib, tl = timeline
    fig, (a, b) = plt.subplots(2, 1)
    cp.plot_warp(tl, 0, library=lib, ax=(a, b))
    texts = [t.get_text() for lg in a.get_children() if isinstance(lg, matplotlib.legend.Legend)
             for t in lg.get_texts()]
    for want in ("walk (from 0.00 s)", "knots (step boundaries)", "linear warp", "smoothed warp (played)",
                 "own clock (slope 1)"):
        assert want in texts, texts
    warp = next(ln for ln in a.get_lines() if ln.get_linestyle() == "-")
    speed = next(ln for ln in b.get_lines() if ln.get_label().startswith("walk"))
    t, tau = (np.asarray(x, float) for x in warp.get_data())
    np.testing.assert_allclose(speed.get_ydata(), np.diff(tau) * 60, rtol=1e-9)
    # The walk holds while the hop joins (Figure 8): it slows below its own pace somewhere.
    assert np.min(speed.get_ydata()) < 0.9
    plt.close(fig)


@pytest.mark.parametrize("slot", [-1, 4, 1.5, True])
def test_warp_rejects_bad_slots(timeline, slot):
    with pytest.raises(ValueError, match="slot"):
        cp.plot_warp(timeline[1], slot)


def _feet_motion(slide):
    """Two feet on the floor 1 m apart, walking a root forward; the left slides at ``slide``."""
    fps, f = 60, 120
    t = np.arange(f) / fps
    p = np.zeros((f, 3, 3))
    p[:, 0] = [0.0, 0.9, 0.0]
    p[:, 1] = [0.1, 0.025, 0.0]
    p[:, 2] = [-0.1, 0.025, 0.5]
    p[:, 1, 2] += slide * t
    return p


def test_feet_legend_reports_the_metrics():
    sync, naive = _feet_motion(0.0), _feet_motion(1.0)
    fig = cp.plot_feet(sync, naive, 60, [1, 2])
    heights, speeds = fig.axes
    labels = [t.get_text() for t in speeds.get_legend().get_texts()]
    assert labels[0].startswith("synchronized: skating 0.000, sliding 0.0 cm/s")
    r = cs.pose.skating_ratio(naive, 60, [1, 2], floor=0.0).ratio
    assert labels[1].startswith(f"naive crossfade: skating {float(r):.3f}") and r > 0.9
    # The speed panel shows the sliding foot's speed on contact frames only.
    lines = speeds.get_lines()
    dashed = [ln for ln in lines if ln.get_linestyle() == "--"]
    v = np.asarray(dashed[0].get_ydata(), float)
    np.testing.assert_allclose(v[np.isfinite(v)], 1.0, atol=1e-6)
    assert heights.get_ylabel() == "foot height above y = 0 (m)"    # the datum it measures from
    plt.close(fig)
    fig = cp.plot_feet(sync, naive, 60, [1, 2], floor=None)
    assert fig.axes[0].get_ylabel() == "foot height above each version's lowest foot (m)"
    plt.close(fig)
    # Any number of versions, by name, one line style each.
    fig = cp.plot_feet({"a": sync, "b": naive, "c": _feet_motion(0.5)}, fps=60, feet=[1, 2])
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert [x.split(":")[0] for x in labels] == ["a", "b", "c"]
    plt.close(fig)


def test_footprints_from_above_side_by_side():
    """One panel per version in path coordinates; contact dots, the sliding ones ringed."""
    versions = {"synchronized": _feet_motion(0.0), "naive crossfade": _feet_motion(1.0)}
    fig = cp.plot_footprints(versions, 60, [1, 2])
    assert len(fig.axes) == 2
    for ax, (name, p) in zip(fig.axes, versions.items()):
        assert ax.get_title(loc="left").startswith(name + ": skating ")
        dots = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and ln.get_linestyle() == "None"]
        contact, ringed = dots[0::2], dots[1::2]
        # Both feet are always in contact (2.5 cm): every frame is a contact dot.
        assert [len(ln.get_xdata()) for ln in contact] == [120, 120]
        rings = sum(len(ln.get_xdata()) for ln in ringed)
        assert rings == (0 if name == "synchronized" else 120)   # the left foot slides at 1 m/s
    # Path axes from the synchronized feet (still, 0.2 m x 0.5 m apart): the sliding left
    # foot of the naive version moves 2 m along the path over the 2 s.
    left = [ln for ln in fig.axes[1].get_lines() if ln.get_marker() == "o"][0]
    u, w = (np.asarray(x, float) for x in left.get_data())
    step = np.hypot(np.diff(u), np.diff(w))
    np.testing.assert_allclose(step, 1.0 / 60, rtol=1e-9)
    assert fig.axes[1].get_xlabel().startswith("along the path (m)")
    assert "in contact (below 5 cm above y = 0)" in [x.get_text() for x in fig.legends[0].get_texts()]
    plt.close(fig)
    fig = cp.plot_footprints(versions, 60, [1, 2], frames=(10, 20))
    assert len(fig.axes[0].get_lines()[1].get_xdata()) == 10
    plt.close(fig)
    with pytest.raises(ValueError, match="no version"):
        cp.plot_footprints({}, 60, [1, 2])

"""Foot contacts, support phases, cycles, soft contacts and calibration (crowdsync.motion._contacts)."""

import dataclasses
import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from crowdsync import Clip, Phase
from crowdsync.motion import _contacts as ct
from crowdsync.motion import _generate as gen
from crowdsync.motion._generate import builtin_clips, builtin_contacts, builtin_motions

DS, RS, LS, FL = (int(p) for p in (Phase.DS, Phase.RS, Phase.LS, Phase.FL))

WALKS = ["cmu_mb2/02_01", "cmu_mb2/02_02", "cmu_mb2/07_01", "cmu_mb2/12_01", "cmu_amc2bvh/02_01"]
RUNS = ["cmu_mb2/02_03", "cmu_mb2/09_01", "cmu_mb2/09_02"]
F32 = dict(rtol=1e-5, atol=1e-7)  # float32 soft contacts, jit or vmap against eager
TRAIN = ["cmu_mb2/02_01", "cmu_mb2/07_01", "cmu_mb2/02_03", "cmu_mb2/09_01"]
HELD_OUT = ["cmu_mb2/02_02", "cmu_mb2/12_01", "cmu_amc2bvh/02_01", "cmu_mb2/09_02"]


# --- the built-in clips: exact recovery -------------------------------------------------
@pytest.mark.parametrize("fps", [24, 30, 60, 120])
def test_generated_contacts_are_recovered_exactly(fps):
    motions, truth = builtin_motions(fps), builtin_contacts(fps)
    for clip in builtin_clips(fps):
        got = ct.detect_contacts(motions[clip.name], cyclic=clip.cyclic)
        assert np.array_equal(got, truth[clip.name]), clip.name


@pytest.mark.parametrize("fps", [24, 30, 60, 120])
def test_generated_phases_are_recovered(fps):
    motions = builtin_motions(fps)
    for clip in builtin_clips(fps):
        got = ct.detect_phases(motions[clip.name], cyclic=clip.cyclic)
        assert isinstance(got, Clip) and got.name == clip.name and got.cyclic == clip.cyclic
        assert got.phases.tolist() == clip.phases.tolist(), clip.name
        np.testing.assert_allclose(got.durations, clip.durations, atol=1.0 / fps)
        assert got.tau0 == pytest.approx(clip.tau0, abs=1.0 / fps)
        assert got.fps == fps
        # Within a frame is what was asked; the convention makes it exact.
        np.testing.assert_allclose(got.durations, clip.durations, atol=1e-9)


def test_given_floor_and_thresholds_in_the_good_range():
    motions, truth = builtin_motions(60), builtin_contacts(60)
    for clip in builtin_clips(60):
        m = motions[clip.name]
        for height, speed in ((0.1, 0.85), (0.3, 1.45)):
            got = ct.detect_contacts(m, cyclic=clip.cyclic, height=height, speed=speed,
                                     floor=gen.TOE_HEIGHT)
            assert np.array_equal(got, truth[clip.name]), (clip.name, height, speed)


def _transformed(m, scale=1.0, shift=(0.0, 0.0, 0.0)):
    p = np.asarray(m.positions, np.float64) * scale + np.asarray(shift)
    return dataclasses.replace(m, positions=p.astype(np.float32))


def test_invariant_to_translation_and_size():
    truth = builtin_contacts(60)
    for name, m in builtin_motions(60).items():
        cyclic = name not in ("jump", "punch")
        for scale, shift in ((1.0, (3.0, -0.4, -7.0)), (1.6, (0.0, 0.0, 0.0)), (0.55, (1.0, 0.2, 2.0))):
            got = ct.detect_contacts(_transformed(m, scale, shift), cyclic=cyclic)
            assert np.array_equal(got, truth[name]), (name, scale)


def test_batched_equals_one_by_one():
    motions = builtin_motions(60)
    a, b = motions["hop_left"], motions["hop_right"]
    c = _transformed(a, 1.3, (0.5, 0.1, 0.0))
    got = ct.detect_contacts([a, b, c], cyclic=True)
    assert got.shape == (3, a.num_frames, 2)
    for i, m in enumerate((a, b, c)):
        assert np.array_equal(got[i], ct.detect_contacts(m, cyclic=True))
    feats = ct.foot_features([a, b], cyclic=True)
    assert feats.heights.shape == (2, a.num_frames, 2) and feats.floor.shape == (2,)
    with pytest.raises(ValueError, match="equal frame counts"):
        ct.detect_contacts([a, motions["walk"]])


def test_floor_estimate_is_robust():
    m = builtin_motions(60)["jump"]
    p = np.array(m.positions)
    p[10, 4, 1] = -0.5  # a one-frame glitch through the floor
    f = ct.foot_features(dataclasses.replace(m, positions=p))
    assert f.floor == pytest.approx(0.025, abs=1e-6)
    # Mostly airborne: only 4 frames (0.07 s) on the floor, the rest well up.
    q = np.array(m.positions)
    q[4:, :, 1] += 0.4
    f = ct.foot_features(dataclasses.replace(m, positions=q))
    assert f.floor == pytest.approx(0.025, abs=1e-6)


# --- phases from contacts: rules --------------------------------------------------------
def _contacts(codes):
    """bool[F, 2] from per-frame phase codes."""
    codes = np.asarray(codes)
    left = (codes == DS) | (codes == LS)
    right = (codes == DS) | (codes == RS)
    return np.stack([left, right], -1)


def test_frame_phases():
    c = np.array([[1, 1], [0, 1], [1, 0], [0, 0]], bool)
    assert ct.frame_phases(c).tolist() == [DS, RS, LS, FL]
    assert ct.frame_phases(np.stack([c, c])).shape == (2, 4)


def test_boundaries_lie_between_frames():
    codes = [RS] * 10 + [DS] * 5 + [LS] * 10
    p, d, t0 = ct.phases_from_contacts(_contacts(codes), 10.0, min_duration=0.0, cyclic=False)
    assert p.tolist() == [RS, DS, LS] and t0 == 0.0
    np.testing.assert_allclose(d, [0.95, 0.5, 0.95])  # the span is (F - 1) / fps = 2.4 s
    p, d, t0 = ct.phases_from_contacts(_contacts(codes), 10.0, min_duration=0.0, cyclic=True)
    # Cyclic: the wrap RS..LS | RS is a boundary at -0.05 s, i.e. 2.45 s; the first run
    # after 0 is DS at 0.95 s.
    assert p.tolist() == [DS, LS, RS]
    assert t0 == pytest.approx(0.95)
    np.testing.assert_allclose(d, [0.5, 1.0, 1.0])
    assert d.sum() == pytest.approx(2.5)


def test_wrap_is_merged_for_cyclic_clips():
    codes = [LS] * 3 + [DS] * 4 + [RS] * 8 + [DS] * 4 + [LS] * 5
    p, d, t0 = ct.phases_from_contacts(_contacts(codes), 20.0, min_duration=0.0, cyclic=True)
    assert p.tolist() == [DS, RS, DS, LS]
    np.testing.assert_allclose(d, [0.2, 0.4, 0.2, 0.4])
    assert t0 == pytest.approx(2.5 / 20)
    clip = Clip("c", p, d, True, t0)
    assert clip.total == pytest.approx(24 / 20)


def test_one_phase_clips():
    for cyclic, total in ((True, 1.0), (False, 0.95)):
        p, d, t0 = ct.phases_from_contacts(np.ones((20, 2), bool), 20.0, cyclic=cyclic)
        assert p.tolist() == [DS] and t0 == 0.0
        np.testing.assert_allclose(d, [total])


def test_short_runs_are_merged():
    fps = 100.0
    # A 2-frame flight flicker inside a right stance fuses with it.
    codes = [DS] * 10 + [RS] * 20 + [FL] * 2 + [RS] * 20 + [DS] * 10
    p, d, _ = ct.phases_from_contacts(_contacts(codes), fps, min_duration=0.04, cyclic=False)
    assert p.tolist() == [DS, RS, DS]
    np.testing.assert_allclose(d, [0.095, 0.42, 0.095])
    # A 2-frame DS flicker between two different phases is split between them.
    codes = [RS] * 20 + [DS] * 2 + [LS] * 20
    p, d, _ = ct.phases_from_contacts(_contacts(codes), fps, min_duration=0.04, cyclic=False)
    assert p.tolist() == [RS, LS]
    np.testing.assert_allclose(d, [0.205, 0.205])
    # At the ends of a non-cyclic clip a short run joins its only neighbour.
    codes = [LS] * 2 + [DS] * 20 + [RS] * 3
    p, d, _ = ct.phases_from_contacts(_contacts(codes), fps, min_duration=0.04, cyclic=False)
    assert p.tolist() == [DS]
    np.testing.assert_allclose(d, [0.24])
    # min_duration = 0 keeps everything.
    p, _, _ = ct.phases_from_contacts(_contacts(codes), fps, min_duration=0.0, cyclic=False)
    assert p.tolist() == [LS, DS, RS]
    # Shortest first: the 1-frame flicker goes before the 3-frame real double support.
    codes = [RS] * 20 + [DS] * 3 + [LS] * 8 + [FL] + [LS] * 8 + [DS] * 3 + [RS] * 20
    p, d, _ = ct.phases_from_contacts(_contacts(codes), fps, min_duration=0.025, cyclic=False)
    assert p.tolist() == [RS, DS, LS, DS, RS]
    np.testing.assert_allclose(d, [0.195, 0.03, 0.17, 0.03, 0.195])


def test_cyclic_merge_across_the_wrap():
    # A flicker at frame 0 between two runs of the same phase fuses them across the wrap.
    codes = [FL] + [RS] * 10 + [DS] * 10 + [RS] * 9
    p, d, t0 = ct.phases_from_contacts(_contacts(codes), 100.0, min_duration=0.02, cyclic=True)
    assert p.tolist() == [DS, RS]
    np.testing.assert_allclose(d, [0.1, 0.2])
    assert t0 == pytest.approx(0.105)
    # Two phases, one too short: a single-phase loop remains.
    codes = [DS] * 28 + [RS] * 2
    p, d, t0 = ct.phases_from_contacts(_contacts(codes), 100.0, min_duration=0.05, cyclic=True)
    assert p.tolist() == [DS] and d.tolist() == [pytest.approx(0.3)] and t0 == 0.0


@settings(max_examples=40, deadline=None)
@given(codes=st.lists(st.integers(0, 3), min_size=2, max_size=60),
       fps=st.sampled_from([20.0, 60.0, 120.0]), min_frames=st.integers(0, 4), cyclic=st.booleans())
def test_phase_sequences_are_always_valid(codes, fps, min_frames, cyclic):
    c = _contacts(codes)
    min_duration = min_frames / fps
    p, d, t0 = ct.phases_from_contacts(c, fps, min_duration=min_duration, cyclic=cyclic)
    Clip("h", p, d, cyclic, t0)  # validates: no equal neighbours, no wrap duplicate, d > 0
    total = len(codes) / fps if cyclic else (len(codes) - 1) / fps
    assert d.sum() == pytest.approx(total)
    assert p.size == 1 or d.min() >= min_duration - 1e-12
    if cyclic:
        assert 0.0 <= t0 < total
    else:
        assert t0 == 0.0
    if min_frames == 0:
        # Without merging, the sequence re-expands to the per-frame phases.
        starts = t0 + np.concatenate([[0.0], np.cumsum(d)[:-1]])
        frame_t = np.arange(len(codes)) / fps
        k = np.searchsorted(starts, frame_t if not cyclic else (frame_t - t0) % total + t0,
                            side="right") - 1
        k = np.where(k < 0, p.size - 1, k)
        assert p[k].tolist() == ct.frame_phases(c).tolist()


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(contacts=np.ones((5, 3), bool)), ValueError, "contacts"),
    (dict(contacts=np.full((5, 2), 2)), ValueError, "booleans"),
    (dict(fps=0.0), ValueError, "fps"),
    (dict(fps="60"), TypeError, "fps"),
    (dict(min_duration=-1.0), ValueError, "min_duration"),
    (dict(min_duration=float("inf")), ValueError, "min_duration"),
    (dict(cyclic="yes"), TypeError, "cyclic"),
    (dict(contacts=np.ones((1, 2), bool)), ValueError, "at least 2"),
])
def test_phases_from_contacts_errors(kwargs, error, match):
    args = dict(contacts=np.ones((5, 2), bool), fps=60.0, min_duration=0.04, cyclic=False)
    args.update(kwargs)
    contacts, fps = args.pop("contacts"), args.pop("fps")
    with pytest.raises(error, match=match):
        ct.phases_from_contacts(contacts, fps, **args)


def test_detect_errors():
    m = builtin_motions(60)["walk"]
    with pytest.raises(ValueError, match="height"):
        ct.detect_contacts(m, height=0.0)
    with pytest.raises(ValueError, match="speed"):
        ct.detect_contacts(m, speed=float("nan"))
    with pytest.raises(TypeError, match="motion"):
        ct.detect_phases(m.positions)
    with pytest.raises(ValueError, match="at least 2 frames"):
        ct.detect_contacts(dataclasses.replace(m, positions=m.positions[:1]))
    with pytest.raises(ValueError, match="floor"):
        ct.detect_contacts(m, floor=float("nan"))


# --- cycles -----------------------------------------------------------------------------
def _repeat(m, times):
    p = np.asarray(m.positions, np.float64)
    step = p[-1, 0] - p[0, 0] + (p[1, 0] - p[0, 0])
    step[1] = 0.0
    long = np.concatenate([p + k * step for k in range(times)]).astype(np.float32)
    return dataclasses.replace(m, name=f"{m.name}_x{times}", positions=long)


@pytest.mark.parametrize("name", ["walk", "run"])
def test_extract_cycle_from_a_repeated_generated_gait(name):
    m = builtin_motions(60)[name]
    clip = {c.name: c for c in builtin_clips(60)}[name]
    cycle = ct.extract_cycle(_repeat(m, 3))
    assert cycle.num_frames == m.num_frames and cycle.name == f"{name}_x3_cycle"
    got = ct.detect_phases(cycle, cyclic=True)
    # The same loop, started at a strike: a rotation of the generator's sequence.
    k = [i for i in range(got.length) if np.roll(got.phases, -i).tolist() == clip.phases.tolist()][0]
    np.testing.assert_allclose(np.roll(got.durations, -k), clip.durations, atol=1e-9)


def test_extract_cycle_errors():
    m = builtin_motions(60)["idle"]
    with pytest.raises(ValueError, match="no complete gait cycle"):
        ct.extract_cycle(m)
    with pytest.raises(ValueError, match="foot"):
        ct.extract_cycle(m, foot="middle")


# --- listing and plotting ---------------------------------------------------------------
def test_print_phases():
    clip = builtin_clips(60)[0]
    buf = io.StringIO()
    ct.print_phases(clip, file=buf)
    text = buf.getvalue()
    assert text.startswith("walk: cyclic, 4 phases, cycle 1.100 s, tau0 0.008 s, 60 fps")
    assert [ln.split()[1] for ln in text.splitlines()[2:]] == ["DS", "RS", "DS", "LS"]
    assert "0.433" in text and "(26.0 frames)" in text


def test_plot_phases():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in ("walk", "jump"):
        m = builtin_motions(60)[name]
        clip = ct.detect_phases(m, cyclic=name == "walk")
        ax = ct.plot_phases(m, clip)
        assert len(ax.lines) == 3              # two feet and the contact height
        assert ax.lines[2].get_ydata()[0] == ct.DEFAULT_HEIGHT
        assert "(leg lengths)" in ax.get_ylabel()
        assert len(ax.patches) >= clip.length  # one band per element at least
        # The legend sits beside the axes, not over the curves.
        ax.figure.canvas.draw()
        legend = ax.get_legend().get_window_extent()
        assert legend.x0 >= ax.get_window_extent().x1
        plt.close(ax.figure)


# --- soft contacts ----------------------------------------------------------------------
def _grid():
    h = np.linspace(0.0, 0.6, 25)
    s = np.linspace(0.0, 3.0, 31)
    hh, ss = np.meshgrid(h, s, indexing="ij")
    return np.stack([hh.ravel(), hh.ravel()[::-1]], -1), np.stack([ss.ravel(), ss.ravel()[::-1]], -1)


def test_soft_contacts_converge_to_hard_ones():
    h, s = _grid()
    ht, st_ = 0.2, 1.3
    hard = (h < ht) & (s < st_)
    away = (np.abs(h / ht - 1) > 0.03) & (np.abs(s / st_ - 1) > 0.03)
    errors = []
    for k in (3.0, 10.0, 30.0, 100.0, 1000.0):
        p = np.asarray(ct.soft_contacts(jnp.asarray(h, jnp.float32), jnp.asarray(s, jnp.float32), ht, st_, k))
        assert p.shape == h.shape and p.dtype == np.float32
        assert np.all((p >= 0) & (p <= 1))
        errors.append(np.abs(p - hard)[away].max())
    assert all(a > b for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 1e-6
    p = np.asarray(ct.soft_contacts(h, s, ht, st_, 1000.0))
    assert np.array_equal(p[away] > 0.5, hard[away])


def test_soft_contacts_grads_float64():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        h = jnp.asarray(rng.uniform(0.0, 0.5, (12, 2)), jnp.float64)
        s = jnp.asarray(rng.uniform(0.0, 3.0, (12, 2)), jnp.float64)

        @jax.jit
        def f(ht, st_, k):
            return ct.soft_contacts(h, s, ht, st_, k)

        check_grads(f, (jnp.float64(0.2), jnp.float64(1.3), jnp.float64(6.0)), order=2,
                    modes=("fwd", "rev"))
        check_grads(jax.jit(lambda hh, ss: ct.soft_contacts(hh, ss, 0.2, 1.3, 6.0)), (h, s),
                    order=1, modes=("rev",))
        assert f(0.2, 1.3, 6.0).dtype == jnp.float64
    assert jnp.zeros(1).dtype == jnp.float32  # x64 did not leak out


def test_soft_contacts_jit_and_vmap():
    h, s = (jnp.asarray(x, jnp.float32) for x in _grid())
    eager = ct.soft_contacts(h, s, 0.2, 1.3, 10.0)
    jitted = jax.jit(ct.soft_contacts)(h, s, 0.2, 1.3, 10.0)
    np.testing.assert_allclose(jitted, eager, **F32)
    ht = jnp.asarray([0.1, 0.2, 0.4], jnp.float32)
    batched = jax.vmap(ct.soft_contacts, in_axes=(None, None, 0, None, None))(h, s, ht, 1.3, 10.0)
    for i in range(3):
        np.testing.assert_allclose(batched[i], ct.soft_contacts(h, s, ht[i], 1.3, 10.0), **F32)


# --- calibration ------------------------------------------------------------------------
def test_calibration_on_generated_clips():
    motions, truth = builtin_motions(60), builtin_contacts(60)
    names = ["walk", "run", "jump", "hop_left"]
    ms = [motions[n] for n in names]
    labels = [truth[n] for n in names]
    cyclic = [n != "jump" for n in names]
    res = ct.calibrate_contacts(ms, labels, init=(0.6, 4.0), steps=200, cyclic=cyclic)
    assert isinstance(res, ct.ContactCalibration)
    assert res.init_height == 0.6 and res.init_speed == 4.0
    assert res.loss.shape == (200,) and res.loss[-1] < 0.5 * res.loss[0]
    assert res.agreement_before < 0.85
    assert res.agreement_after == 1.0
    assert res.height > 0 and res.speed > 0
    # The fitted thresholds detect the exact phases of every clip.
    for n, cy in zip(names, cyclic):
        got = ct.detect_contacts(motions[n], cyclic=cy, height=res.height, speed=res.speed)
        assert np.array_equal(got, truth[n]), n


def test_calibration_errors():
    m = builtin_motions(60)["walk"]
    y = builtin_contacts(60)["walk"]
    with pytest.raises(ValueError, match=r"labels\[0\]"):
        ct.calibrate_contacts([m], [y[:-1]])
    with pytest.raises(ValueError, match="labels"):
        ct.calibrate_contacts([m, m], [y])
    with pytest.raises(ValueError, match="init"):
        ct.calibrate_contacts([m], [y], init=(0.1, -1.0))
    with pytest.raises(ValueError, match="steps"):
        ct.calibrate_contacts([m], [y], steps=0)
    with pytest.raises(ValueError, match="learning_rate"):
        ct.calibrate_contacts([m], [y], learning_rate=0.0)


def test_displacement_contacts_rule():
    m = builtin_motions(60)["idle"]
    assert ct.displacement_contacts(m).all()
    # A foot gliding at 0.8 m/s is "still" for HumanML3D (4 cm per 1/20 s), at 1 m/s not.
    for speed, still in ((0.8, True), (1.0, False)):
        p = np.array(m.positions, np.float64)
        t = np.arange(m.num_frames) / m.fps
        p[:, [3, 4], 2] += (speed * t)[:, None]
        got = ct.displacement_contacts(dataclasses.replace(m, positions=p.astype(np.float32)))
        assert np.all(got[:, 0] == still) and got[:, 1].all()


# --- real captures ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def real(mocap_dir):
    from crowdsync.motion import _bvh as bvh
    out = {}
    for rel in sorted(set(WALKS + RUNS + TRAIN + HELD_OUT)):
        path = mocap_dir / f"{rel}.bvh"
        if not path.exists():
            pytest.skip(f"{path} missing")
        out[rel] = bvh.read_bvh(path)
    return out


def _is_pattern(phases, pattern):
    n = len(pattern)
    return any(all(p == pattern[(i + o) % n] for i, p in enumerate(phases)) for o in range(n))


def _cycle_from_phases(clip):
    """Median time between successive starts of the same single-support phase.

    A clip too short to hold two of either (09_02) uses twice the step: the time between
    successive starts of the two single supports.
    """
    starts = clip.tau0 + np.concatenate([[0.0], np.cumsum(clip.durations)[:-1]])
    starts, phases = starts[1:], clip.phases[1:]  # skip the partial first run
    out = []
    for code in (RS, LS):
        out += list(np.diff(starts[phases == code]))
    if not out:
        out = list(2 * np.diff(starts[(phases == RS) | (phases == LS)]))
    return float(np.median(out))


def _cycle_from_height_minima(m):
    """Median time between successive minima of each foot's (smoothed) height."""
    f = ct.foot_features(m)
    sigma = 0.08 * m.fps
    k = np.arange(-int(4 * sigma), int(4 * sigma) + 1)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    g /= g.sum()
    w = int(0.15 * m.fps)
    minima = []
    for side in range(2):
        x = np.convolve(np.pad(f.heights[:, side], k.size // 2, mode="edge"), g, mode="valid")
        minima.append([t for t in range(3, x.size - 3) if x[t] == x[max(0, t - w):t + w + 1].min()])
    same = [d for ts in minima for d in np.diff(ts)]
    if same:
        return float(np.median(same)) / m.fps
    both = sorted([(t, s) for s, ts in enumerate(minima) for t in ts])
    return 2 * float(np.median([b[0] - a[0] for a, b in zip(both, both[1:]) if a[1] != b[1]])) / m.fps


@pytest.mark.mocap
@pytest.mark.parametrize("rel, pattern", [(w, [RS, DS, LS, DS]) for w in WALKS]
                         + [(r, [RS, FL, LS, FL]) for r in RUNS])
def test_real_walks_and_runs_alternate(real, rel, pattern):
    m = real[rel]
    clip = ct.detect_phases(m)
    names = [Phase(int(p)).name for p in clip.phases]
    assert clip.length >= 5, names
    assert _is_pattern(clip.phases.tolist(), pattern), names
    measured = _cycle_from_height_minima(m)
    detected = _cycle_from_phases(clip)
    assert detected == pytest.approx(measured, rel=0.10), (detected, measured)


@pytest.mark.mocap
@pytest.mark.parametrize("rel", ["cmu_mb2/02_01", "cmu_mb2/07_01", "cmu_mb2/12_01", "cmu_mb2/02_03"])
def test_real_extract_cycle(real, rel):
    m = real[rel]
    cycle = ct.extract_cycle(m)
    clip = ct.detect_phases(cycle, cyclic=True)
    walk = rel != "cmu_mb2/02_03"
    assert clip.length == 4
    assert _is_pattern(clip.phases.tolist(), [RS, DS, LS, DS] if walk else [RS, FL, LS, FL])
    assert clip.total == pytest.approx(_cycle_from_phases(ct.detect_phases(m)), rel=0.10)


@pytest.mark.mocap
def test_real_calibration_against_humanml3d_labels(real):
    """Fit on four clips, check on four others (HumanML3D's displacement rule as labels)."""
    labels = {r: ct.displacement_contacts(m) for r, m in real.items()}
    res = ct.calibrate_contacts([real[r] for r in TRAIN], [labels[r] for r in TRAIN],
                                init=(0.1, 0.5), steps=200)
    assert res.agreement_after > res.agreement_before + 0.03
    assert res.loss[-1] < res.loss[0]
    held = [real[r] for r in HELD_OUT]
    before = ct.contact_agreement(held, [labels[r] for r in HELD_OUT], height=0.1, speed=0.5)
    after = ct.contact_agreement(held, [labels[r] for r in HELD_OUT], height=res.height, speed=res.speed)
    frames = np.array([m.num_frames for m in held])
    pooled = float((after * frames).sum() / frames.sum())
    assert np.all(after > before)
    assert pooled >= 0.95, (after, pooled)  # measured: 0.960 (per clip 0.931 to 0.969)
    assert np.all(after >= 0.92)
    # The defaults are about as good as the fit.
    default = ct.contact_agreement(held, [labels[r] for r in HELD_OUT])
    assert float((default * frames).sum() / frames.sum()) >= 0.95

"""Reading simulators' tracks as they come: formats, column names, and every bad case treated and counted."""

import math
import sys

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

import crowdsync as cs

ATOL = 1e-9


def _write(tmp_path, text, name="t.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


def _walk_rows(fps=30.0, seconds=2.0, agents=(1, 2), speed=1.3, x0=0.0, y0=0.0):
    """``(agent, time, x, y)`` rows of agents walking along +x, 1 m apart in y."""
    rows = []
    for k in range(round(seconds * fps)):
        t = k / fps
        for j, a in enumerate(agents):
            rows.append((a, t, x0 + speed * t, y0 + float(j)))
    return rows


def _csv(rows, sep=",", header=("agent", "time", "x", "y"), decimals=None):
    fmt = (lambda v: repr(float(v))) if decimals is None else (lambda v: f"{float(v):.{decimals}f}")
    lines = [sep.join(header)]
    for a, t, x, y in rows:
        lines.append(sep.join([str(a), fmt(t), fmt(x), fmt(y)]))
    return "\n".join(lines) + "\n"


def test_30hz_times_with_4_decimals_read_on_the_grid(tmp_path):
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows(), decimals=4)))
    assert t.dt == pytest.approx(1 / 30, abs=1e-12) and t.report.dt_from == "1/round(1/median step)"
    assert t.num_frames == 60 and t.alive.all()
    assert 0 < t.report.time_snap_max <= 0.01          # 4 decimals: within 0.005 ms of 1/30 s steps
    assert t.report.messages == ()                       # a clean file: nothing treated


@settings(deadline=None, max_examples=30)
@given(st.sampled_from([10.0, 12.5, 24.0, 25.0, 30.0, 50.0, 60.0]), st.integers(3, 6))
def test_rounded_times_snap_at_any_common_rate(fps, decimals):
    # 10^-d / 2 s of rounding is under a quarter of a step for d >= 3 up to 60 Hz.
    rows = _walk_rows(fps=fps, seconds=1.0)
    a = np.array([r[0] for r in rows])
    times = np.round(np.array([r[1] for r in rows]), decimals)
    t = cs.tracks.tracks_from_samples(a, times, [r[2] for r in rows], [r[3] for r in rows])
    assert t.dt == pytest.approx(1 / fps, rel=1e-9) and t.num_frames == int(fps) and t.alive.all()


@pytest.mark.parametrize("sep", [";", "\t", " ", "  "])
def test_separators_are_sniffed(tmp_path, sep):
    base = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows()), "base.csv"))
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows(), sep=sep)))
    np.testing.assert_allclose(t.position, base.position, atol=ATOL)
    assert t.agent.tolist() == [1, 2]


def test_semicolon_files_may_use_decimal_commas(tmp_path):
    text = "agent;time;x;y\n1;0,0;1,5;2,0\n1;0,1;1,6;2,0\n"
    t = cs.tracks.read_tracks(_write(tmp_path, text))
    np.testing.assert_allclose(t.position[:, 0], [[1.5, -2.0], [1.6, -2.0]], atol=ATOL)


def test_text_ids(tmp_path):
    rows = [(f"ped_{a}", t, x, y) for a, t, x, y in _walk_rows(agents=(4, 10))]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    assert t.agent.tolist() == ["ped_10", "ped_4"] and t.agent.dtype.kind == "U"


@pytest.mark.parametrize("header, columns", [
    (("pedestrianId", "simTime", "x", "y"), None),                            # Vadere, comma separated
    (("pedestrianId", "simTime", "startX-PID1", "startY-PID1"), None),        # Vadere's processor suffixes
    (("id", "time", "pos_x", "pos_y"), None),                                 # JuPedSim's column names
    (("ped", "t", "px", "py"), None),                                          # a social-force dump
    (("who", "when", "east", "north"), {"agent": "who", "time": "when", "x": "east", "y": "north"}),
    (("who", "when", "east", "north"), "agent=who,time=when,x=east,y=north"),
])
def test_simulators_column_names_and_a_mapping(tmp_path, header, columns):
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows(), header=header)), columns=columns)
    assert t.agent.tolist() == [1, 2] and t.num_frames == 60
    roles = dict(t.report.columns)
    assert roles["agent"] == header[0] and roles["x"] == header[2]


def test_vadere_space_separated_output(tmp_path):
    # Vadere's event output: one footstep per row, x, y its start (the grid here is 0.4 s).
    text = ("pedestrianId simTime endTime-PID1 startX-PID1 startY-PID1 endX-PID1 endY-PID1 targetId-PID2\n"
            "1 0.0 0.4 1.0 2.0 1.5 2.0 1\n1 0.4 0.8 1.5 2.0 2.0 2.0 1\n1 0.8 1.2 2.0 2.0 2.5 2.0 1\n")
    t = cs.tracks.read_tracks(_write(tmp_path, text, "postvis.traj"))
    assert t.dt == pytest.approx(0.4) and t.num_frames == 3
    np.testing.assert_allclose(t.position[:, 0, 0], [1.0, 1.5, 2.0], atol=ATOL)


def test_jpscore_plain_text_with_frames_and_a_framerate_comment(tmp_path):
    text = ("#description: jpscore (0.8.4)\n#framerate: 16.00\n#ID: the agent ID\n"
            "#ID\tFR\tX\tY\tZ\tA\tB\tANGLE\tCOLOR\n"
            "1\t0\t3.30\t3.33\t0.00\t0.18\t0.25\t-90.00\t0\n1\t1\t3.35\t3.33\t0.00\t0.18\t0.25\t-90.00\t0\n"
            "2\t1\t4.50\t4.44\t0.00\t0.18\t0.25\t-90.00\t0\n2\t2\t4.50\t4.50\t0.00\t0.18\t0.25\t-90.00\t0\n")
    t = cs.tracks.read_tracks(_write(tmp_path, text, "traj.txt"))
    assert t.dt == pytest.approx(1 / 16) and t.num_frames == 3 and t.agent.tolist() == [1, 2]
    assert np.isnan(t.heading).all()                   # ANGLE is the ellipse's, in degrees: not a heading
    with pytest.raises(ValueError, match="a frame column and no time column: give dt"):
        cs.tracks.read_tracks(_write(tmp_path, "id,frame,x,y\n1,0,0,0\n1,1,0,0\n", "f.csv"))


def test_heading_vectors(tmp_path):
    text = "id,frame,pos_x,pos_y,ori_x,ori_y\n5,0,0,0,0,1\n5,1,0,0.05,0,1\n"
    t = cs.tracks.read_tracks(_write(tmp_path, text), dt=0.04)
    assert abs(abs(t.heading[0, 0]) - math.pi) < ATOL      # the simulator's +y: crowdsync's -Z


def test_far_coordinates_are_recentred_in_float64(tmp_path):
    near = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows(), decimals=4), "near.csv"))
    far = cs.tracks.read_tracks(_write(tmp_path, _csv(_walk_rows(x0=500000.0, y0=5600000.0), decimals=4), "far.csv"))
    o = np.asarray(far.origin)
    assert far.report.origin == (float(o[0]), float(o[1])) and abs(o[0] - 500001.0) <= 1 and o[1] == -5600000.0
    # Relative positions keep the millimetres even once cast to float32 (they would not absolutely:
    # float32 steps are 3 cm at x = 500 000 and 0.5 m at 5 600 000).
    world = near.position + [500000.0, -5600000.0]
    np.testing.assert_allclose(far.position + o, world, rtol=0, atol=1e-6)
    assert np.abs(far.position.astype(np.float32) + o - world).max() < 1e-5
    assert np.abs((far.position + o).astype(np.float32) - world).max() > 1e-2
    assert np.abs(near.origin).max() == 0                    # a scene near 0 is not moved
    pinned = cs.tracks.read_tracks(tmp_path / "near.csv", origin=(1.0, 1.0))
    np.testing.assert_allclose(pinned.position + pinned.origin, near.position, atol=ATOL)
    u = tmp_path / "back.csv"
    cs.tracks.write_tracks(u, far)                           # the origin is added back
    again = cs.tracks.read_tracks(u)
    np.testing.assert_allclose(again.position + again.origin, far.position + far.origin, atol=1e-6)


def test_a_50m_teleport_splits_the_agent(tmp_path):
    rows = [(a, t, x + (50.0 if (a == 2 and t >= 1.0) else 0.0), y) for a, t, x, y in _walk_rows()]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    r = t.report
    assert r.teleports_split == 1 and r.agents_in == 2 and r.agents == 3 and t.agent.tolist() == [1, 2, 3]
    assert "1 jump(s) faster than 12 m/s split their agent" in r.messages[0] and "agent 2 at 1 s" in r.messages[0]
    assert t.alive[:30, 1].all() and not t.alive[30:, 1].any()            # agent 2 up to the jump
    assert not t.alive[:30, 2].any() and t.alive[30:, 2].all()            # the new agent 3 after it
    speed = np.hypot(*np.diff(t.position, axis=0).transpose(2, 0, 1)) / t.dt
    assert speed[np.logical_and(t.alive[1:], t.alive[:-1])].max() < 12.0


def test_text_ids_split_with_a_suffix(tmp_path):
    rows = [(f"ped_{a}", t, x + (50.0 if t >= 1.0 else 0.0), y) for a, t, x, y in _walk_rows(agents=(4,))]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    assert t.agent.tolist() == ["ped_4", "ped_4~2"]


def test_gaps_short_are_filled_long_split(tmp_path):
    # Agent 1 misses 0.1 s (3 samples), agent 2 misses 1 s and comes back 1.3 m on.
    rows = [r for r in _walk_rows(seconds=3.0) if not (r[0] == 1 and 1.0 <= r[1] < 1.1)
            and not (r[0] == 2 and 1.0 <= r[1] < 2.0)]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    r = t.report
    assert r.gaps_filled == 1 and r.gaps_split == 1 and t.agent.tolist() == [1, 2, 3]
    assert t.alive[:, 0].all()
    np.testing.assert_allclose(t.position[30:33, 0, 0], 1.3 * np.arange(30, 33) / 30, atol=1e-9)  # interpolated
    assert t.alive[:30, 1].all() and not t.alive[30:, 1].any() and t.alive[60:, 2].all() and not t.alive[:60, 2].any()
    assert any("gap(s) longer than 0.25 s split" in m for m in r.messages)
    assert any("gap(s) of up to 0.25 s filled" in m for m in r.messages)


def test_one_sample_agents_are_dropped(tmp_path):
    rows = _walk_rows() + [(7, 0.5, 3.0, 3.0), (8, 1.0, 4.0, 4.0)]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    assert t.agent.tolist() == [1, 2] and t.report.one_sample_dropped == 2 and t.report.agents_in == 4
    with pytest.raises(ValueError, match="no agent has two samples"):
        cs.tracks.read_tracks(_write(tmp_path, "agent,time,x,y\n1,0,0,0\n2,0.1,0,0\n", "one.csv"))


def test_a_dt_that_leaves_agents_absent_every_other_frame_is_refused(tmp_path):
    f = _write(tmp_path, _csv(_walk_rows(), decimals=4))
    with pytest.raises(ValueError, match=r"dt: 0.0166667 s \(given\) leaves 2 agent\(s\) absent on 1 of every 2 "
                                         r"frames .* give dt 0.0333333 or leave it out"):
        cs.tracks.read_tracks(f, dt=1 / 60)
    assert cs.tracks.read_tracks(f, dt=1 / 30).num_frames == 60


def test_duplicates_dropped_when_equal_refused_when_not(tmp_path):
    rows = _walk_rows()
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows + rows[5:9])))
    assert t.report.duplicates_dropped == 4 and t.num_frames == 60
    bad = rows + [(rows[5][0], rows[5][1], rows[5][2] + 0.5, rows[5][3])]
    with pytest.raises(ValueError, match=r"t.csv:\d+: time: agent 2 already has a different sample at"):
        cs.tracks.read_tracks(_write(tmp_path, _csv(bad)))


def test_non_finite_rows_are_dropped_and_counted(tmp_path):
    text = _csv(_walk_rows()).replace("\n1,0.5,0.65,0.0\n", "\n1,0.5,nan,0.0\n")
    assert "nan" in text
    t = cs.tracks.read_tracks(_write(tmp_path, text))
    assert t.report.nonfinite_dropped == 1 and t.report.gaps_filled == 1 and t.alive.all()
    assert "t.csv:32: 1 row(s) with a non-finite time or position dropped" in t.report.messages[0]


def test_bad_mappings_and_tolerances_name_the_field(tmp_path):
    f = _write(tmp_path, _csv(_walk_rows()))
    with pytest.raises(ValueError, match=r"columns: 'speed' is not a role"):
        cs.tracks.read_tracks(f, columns={"speed": "v"})
    with pytest.raises(ValueError, match=r"columns: agent='who': no such column \(the header has agent, time, x, y\)"):
        cs.tracks.read_tracks(f, columns="agent=who")
    with pytest.raises(ValueError, match=r"columns: 'agent' must be role=column"):
        cs.tracks.read_tracks(f, columns="agent")
    with pytest.raises(ValueError, match=r"time_tolerance: 0.6 must be < 0.5"):
        cs.tracks.read_tracks(f, time_tolerance=0.6)
    with pytest.raises(ValueError, match=r"header: missing column\(s\) agent"):
        cs.tracks.read_tracks(_write(tmp_path, "name,time,x,y\n", "h.csv"))


def test_parquet_read_with_pyarrow(tmp_path):
    pa = pytest.importorskip("pyarrow", reason="pyarrow is not installed (pip install 'crowdsync[parquet]')")
    import pyarrow.parquet as pq

    rows = _walk_rows()
    table = pa.table({"pedestrianId": [f"p{r[0]}" for r in rows], "simTime": [r[1] for r in rows],
                      "x": [r[2] for r in rows], "y": [r[3] for r in rows]})
    pq.write_table(table, tmp_path / "t.parquet")
    t = cs.tracks.read_tracks(tmp_path / "t.parquet")
    base = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    assert t.agent.tolist() == ["p1", "p2"]
    np.testing.assert_allclose(t.position, base.position, atol=ATOL)


def test_parquet_without_pyarrow_is_refused_not_read_as_text(tmp_path, monkeypatch):
    f = tmp_path / "t.parquet"
    f.write_bytes(b"PAR1\x00\x00garbage")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ImportError, match=r'reading Parquet needs pyarrow: pip install "crowdsync\[parquet\]"'):
        cs.tracks.read_tracks(f)
    # A Parquet file under another suffix is binary: refused, not parsed as text.
    g = tmp_path / "t.csv"
    g.write_bytes(b"PAR1\x00\x00garbage")
    with pytest.raises(ValueError, match="a binary file, not a text table"):
        cs.tracks.read_tracks(g)


def test_the_sample_format_reads(tmp_path):
    # The shipped sample's header: agent,time,x,y,heading (headings in radians from +x).
    text = "agent,time,x,y,heading\n" + "".join(
        f"{a},{k / 30:.4f},{1.2 * k / 30:.4f},{2.0 * a:.4f},0.0000\n" for k in range(30) for a in (1, 2))
    t = cs.tracks.read_tracks(_write(tmp_path, text))
    assert t.num_agents == 2 and t.num_frames == 30
    np.testing.assert_allclose(t.heading, math.pi / 2, atol=1e-9)     # +x faces crowdsync's +X: π/2


def test_a_one_sample_spike_is_dropped_not_split(tmp_path):
    rows = [(a, t, x, y + (0.6 if (a == 1 and round(t * 30) == 20) else 0.0)) for a, t, x, y in _walk_rows()]
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows)))
    r = t.report
    assert r.spikes_dropped == 1 and r.gaps_filled == 1 and r.teleports_split == 0 and t.num_agents == 2
    assert "1 spike(s) (one sample off the track faster than 12 m/s and back) dropped" in r.messages[0]
    assert t.position[20, 0, 1] == pytest.approx(0.0, abs=1e-9)     # filled on the line, not the spike


def test_a_given_dt_written_short_reads_as_the_rate_it_means(tmp_path):
    # 0.0333 s drifts 0.8 steps off a 30 Hz grid in 60 s; it is taken as 1/30 (and said so).
    rows = _walk_rows(seconds=60.0, agents=(1,))
    t = cs.tracks.read_tracks(_write(tmp_path, _csv(rows, decimals=4)), dt=0.0333)
    assert t.dt == pytest.approx(1 / 30, abs=1e-12) and t.report.dt_from == "given, as 1/round(1/dt)"
    assert t.num_frames == 1800 and "dt: 0.0333 s taken as 1/30 s" in t.report.messages[0]
    with pytest.raises(ValueError, match=r"steps off the grid .* dt given\)"):
        cs.tracks.read_tracks(tmp_path / "t.csv", dt=0.0340)

"""Tracks in: the simulator frame mapping (a rotation, not a mirror), the CSV format, JuPedSim's SQLite."""

import math
import sqlite3

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

import crowdsync as cs
from crowdsync.pose import _positions as _P  # the position blend (private), the reference here
from crowdsync.motion._generate import FEET, builtin_clips, builtin_contacts

ATOL = 1e-9   # float64 coordinate round trips
POSE_ATOL = 1e-5  # float32 poses, metres


def _first_strike_side(direction_sim, mapping):
    """Poses the built-in walk (its right foot lands first) along ``direction_sim``, maps it
    to crowdsync with ``mapping`` and back with the inverse of the same mapping, and
    returns the sign of the landing foot's side: negative is right of travel (z up)."""
    walk = {c.name: c for c in builtin_clips(60)}["walk"]
    contacts = builtin_contacts(60)["walk"]
    # Frame 1 is the first with the right foot down and the left one up (DS, then RS).
    first = 1 + int(np.argmax(contacts[1:, 1] & ~contacts[1:, 0]))
    assert contacts[first].tolist() == [False, True]
    d = np.asarray(direction_sim, np.float64)
    d = d / np.linalg.norm(d)
    root_sim = np.array([3.0, -2.0])
    root_cs, heading = mapping(root_sim, d)
    world = np.asarray(_P.to_world(walk.poses.local[first], root_cs, heading, walk.poses.leg_length),
                       np.float64)
    right_ankle = world[FEET.right_ankle]
    root = world[0]
    # Back to the simulator's (x, y) with the mapping's inverse: x = X, y = -Z (or +Z).
    back = mapping.inverse(right_ankle[[0, 2]]) - mapping.inverse(root[[0, 2]])
    return float(d[0] * back[1] - d[1] * back[0])


class _Rotation:
    def __call__(self, p, d):
        g, h = cs.tracks.from_simulator(p, d)
        return g, h

    @staticmethod
    def inverse(g):
        return cs.tracks.to_simulator(g)[0]


class _Mirror:
    """The mapping the issue found in the old example: z = +y (a mirror)."""

    def __call__(self, p, d):
        return np.array([p[0], p[1]]), math.atan2(d[0], d[1])

    @staticmethod
    def inverse(g):
        return np.array([g[0], g[1]])


@settings(deadline=None)  # the first example compiles to_world
@given(st.floats(-math.pi, math.pi))
def test_right_foot_first_stays_right_after_the_mapping(angle):
    d = (math.cos(angle), math.sin(angle))
    assert _first_strike_side(d, _Rotation()) < -0.05          # right of travel: right-footed
    assert _first_strike_side(d, _Mirror()) > 0.05             # the mirror makes it left-footed


@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2), st.floats(-math.pi, math.pi))
def test_mapping_is_a_proper_rotation(p, angle):
    d = np.array([math.cos(angle), math.sin(angle)])
    g, h = cs.tracks.from_simulator(np.array(p), d)
    # The 3-D map (x, y, up) → (x, up, -y) has determinant +1.
    m = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    assert np.linalg.det(m) == pytest.approx(1.0)
    np.testing.assert_allclose(g, (m @ np.array([p[0], p[1], 0.0]))[[0, 2]], atol=ATOL)
    # The heading faces the mapped direction: (sin h, cos h) = (dx, -dy).
    np.testing.assert_allclose([math.sin(h), math.cos(h)], [d[0], -d[1]], atol=ATOL)
    back, dd = cs.tracks.to_simulator(g, h)
    np.testing.assert_allclose(back, p, atol=ATOL)
    np.testing.assert_allclose(dd, d, atol=ATOL)


def test_simulator_heading_conventions():
    # Facing the simulator's +y (north) is facing crowdsync's -Z: heading π.
    _, h = cs.tracks.from_simulator([0.0, 0.0], [0.0, 1.0])
    assert abs(abs(h) - math.pi) < ATOL
    _, h = cs.tracks.from_simulator([0.0, 0.0], [1.0, 0.0])       # +x stays +x: heading π/2
    assert h == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="positions"):
        cs.tracks.from_simulator(np.zeros(3))
    with pytest.raises(ValueError, match="directions"):
        cs.tracks.from_simulator(np.zeros(2), np.zeros(3))


CSV = """agent,time,x,y,heading
7,0.0,1.5,2.0,1.5707963267948966
7,0.1,1.5,2.13,
3,0.1,0.0,0.0,0.0
3,0.2,0.1,0.0,0.0
7,0.3,1.5,2.4,3.141592653589793
"""


def test_read_tracks(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text(CSV)
    t = cs.tracks.read_tracks(f)
    assert t.agent.tolist() == [3, 7]
    assert t.dt == pytest.approx(0.1) and t.num_frames == 4 and t.num_agents == 2
    np.testing.assert_allclose(t.time, [0.0, 0.1, 0.2, 0.3], atol=1e-12)
    # Agent 7 misses 0.2 s: a gap of one step, filled (linear), and reported.
    assert t.alive.tolist() == [[False, True], [True, True], [True, True], [False, True]]
    assert t.report.gaps_filled == 1 and t.report.gaps_split == 0 and len(t.report.messages) == 1
    # Ground (x, z = -y); held where absent (the first sample before entering, the last after).
    np.testing.assert_allclose(t.position[:, 1], [[1.5, -2.0], [1.5, -2.13], [1.5, -2.265], [1.5, -2.4]],
                               atol=ATOL)
    np.testing.assert_allclose(t.position[:, 0], [[0.0, 0.0], [0.0, 0.0], [0.1, 0.0], [0.1, 0.0]], atol=ATOL)
    # Heading π/2 from +x is the simulator's +y: crowdsync's π; 0 is +x: π/2; π is -x: -π/2.
    assert abs(abs(t.heading[0, 1]) - math.pi) < ATOL and np.isnan(t.heading[1, 1])
    assert t.heading[1, 0] == pytest.approx(math.pi / 2) and t.heading[3, 1] == pytest.approx(-math.pi / 2)
    assert np.isnan(t.heading[0, 0])


def test_tracks_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    f, n = 6, 3
    alive = rng.random((f, n)) < 0.7
    alive[0] = alive[-1] = True
    rows = np.argwhere(alive)
    # Walkers (1-2 m/s), far apart; the missing samples are short gaps, filled on reading.
    start, vel = rng.normal(size=(n, 2)) * 10, rng.uniform(-1.4, 1.4, (n, 2))
    pos = start[rows[:, 1]] + vel[rows[:, 1]] * (rows[:, 0, None] / 30.0)
    head = rng.uniform(-3, 3, rows.shape[0])
    t = cs.tracks.tracks_from_samples(np.array([10, 20, 30])[rows[:, 1]], rows[:, 0] / 30.0,
                               pos[:, 0], pos[:, 1], head)
    path = tmp_path / "r.csv"
    cs.tracks.write_tracks(path, t)
    u = cs.tracks.read_tracks(path)
    assert t.num_frames == f and t.dt == pytest.approx(1 / 30)
    assert u.agent.tolist() == t.agent.tolist() and np.array_equal(u.alive, t.alive)
    np.testing.assert_allclose(u.position, t.position, atol=ATOL)
    np.testing.assert_allclose(np.where(t.alive, u.heading, 0), np.where(t.alive, t.heading, 0), atol=ATOL)


@pytest.mark.parametrize("text, match", [
    ("", r"t.csv:1: empty file"),
    ("agent,time,x\n", r"t.csv:1: header: missing column\(s\) y"),
    ("agent,time,x,y\n1,0.0,abc,2\n", r"t.csv:2: x: 'abc' is not a number"),
    ("agent,time,x,y\n1,0.0,1,2\n1,0.1,1,nan\n", r"t.csv: no agent has two samples"),
    ("agent,time,x,y\n1.5,0.0,1,2\n", r"t.csv:2: agent: '1.5' is not an integer id"),
    ("agent,time,x,y\n1,0.0,1,2\n1,0.0,1,3\n", r"t.csv:3: time: agent 1 already has a different sample at 0.0 s "
                                          r"\(line 2\)"),
    ("agent,time,x,y\n1,0.0,1,2\n1,0.1,1,2\n2,0.2,1,2\n2,0.33,1,2\n",
     r"t.csv:5: time: 0.33 is 0.30 steps off the grid 0.0 \+ k × 0.1 s \(tolerance 0.25 steps"),
    ("agent,time,x,y\n1,0.0,1\n", r"t.csv:2: expected 4 fields, got 3"),
    ("agent,time,x,y,heading\n1,0.0,1,2,north\n", r"t.csv:2: heading: 'north' is not a number"),
    ("agent,time,x,y\n", r"t.csv:2: no samples"),
])
def test_read_tracks_errors_name_line_and_field(tmp_path, text, match):
    f = tmp_path / "t.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        cs.tracks.read_tracks(f)


def _jupedsim_db(path, fps, rows):
    """A file with JuPedSim's SqliteTrajectoryWriter schema (version 2)."""
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE trajectory_data (frame INTEGER NOT NULL, id INTEGER NOT NULL, pos_x REAL NOT NULL,"
                " pos_y REAL NOT NULL, ori_x REAL NOT NULL, ori_y REAL NOT NULL)")
    con.execute("CREATE TABLE metadata(key TEXT NOT NULL UNIQUE PRIMARY KEY, value TEXT NOT NULL)")
    con.executemany("INSERT INTO metadata VALUES(?, ?)", (("version", 2), ("fps", fps)))
    con.executemany("INSERT INTO trajectory_data VALUES(?, ?, ?, ?, ?, ?)", rows)
    con.commit()
    con.close()


def test_read_jupedsim_schema(tmp_path):
    db = tmp_path / "traj.sqlite"
    _jupedsim_db(db, 25.0, [(0, 5, 1.0, 2.0, 0.0, 1.0), (1, 5, 1.0, 2.04, 0.0, 1.0), (1, 9, 4.0, 4.0, 1.0, 0.0),
                            (2, 9, 4.04, 4.0, 1.0, 0.0), (2, 12, 0.0, 0.0, 1.0, 0.0)])
    t = cs.tracks.read_jupedsim(db)
    assert t.agent.tolist() == [5, 9] and t.dt == pytest.approx(0.04)
    np.testing.assert_allclose(t.time, [0.0, 0.04, 0.08])
    assert t.alive.tolist() == [[True, False], [True, True], [False, True]]
    assert t.report.one_sample_dropped == 1 and "one sample dropped (first: agent 12" in t.report.messages[0]
    np.testing.assert_allclose(t.position[1], [[1.0, -2.04], [4.0, -4.0]], atol=ATOL)
    assert abs(abs(t.heading[0, 0]) - math.pi) < ATOL and t.heading[1, 1] == pytest.approx(math.pi / 2)
    bad = tmp_path / "bad.sqlite"
    sqlite3.connect(bad).close()
    with pytest.raises(ValueError, match="not a JuPedSim trajectory database"):
        cs.tracks.read_jupedsim(bad)


def test_read_jupedsim_from_the_simulator(tmp_path):
    jps = pytest.importorskip("jupedsim", reason="jupedsim is not installed (pip install --no-deps 'jupedsim<2')")
    shapely = pytest.importorskip("shapely")
    db = tmp_path / "sim.sqlite"
    sim = jps.Simulation(model=jps.CollisionFreeSpeedModel(), geometry=shapely.box(0, 0, 10, 10), dt=0.01,
                         trajectory_writer=jps.SqliteTrajectoryWriter(output_file=db, every_nth_frame=4,
                                                                                   commit_every_nth_write=1))
    stage = sim.add_waypoint_stage((9.0, 5.0), 0.5)
    journey = sim.add_journey(jps.JourneyDescription([stage]))
    sim.add_agent(jps.CollisionFreeSpeedModelAgentParameters(position=(1.0, 5.0), journey_id=journey,
                                                            stage_id=stage, desired_speed=1.2))
    for _ in range(200):
        sim.iterate()
    x_end = sim.agents().__next__().position[0]
    del sim
    t = cs.tracks.read_jupedsim(db)
    assert t.num_agents == 1 and t.dt == pytest.approx(0.04)
    # It walks toward +x (crowdsync heading π/2), x growing to the simulator's last position.
    assert t.position[-1, 0, 0] == pytest.approx(x_end, abs=0.1)
    moving = np.diff(t.position[:, 0, 0]) > 0.01
    assert moving.sum() > 20
    np.testing.assert_allclose(np.sin(t.heading[1:][moving, 0]), 1.0, atol=0.05)


def _walkers_csv(path):
    """Four agents at 20 fps for 4 s: a walker along +x, a runner along y, one entering at
    1 s, one leaving at 2 s."""
    dt, f = 0.05, 80
    t = np.arange(f) * dt
    rows = []
    for k in range(f):
        rows.append((1, t[k], 1.3 * t[k], 0.0))
        rows.append((2, t[k], 5.0, 3.0 * t[k]))
        if t[k] >= 1.0:
            rows.append((3, t[k], 2.0 - 0.7 * (t[k] - 1.0), 1.0))
        if t[k] < 2.0:
            rows.append((4, t[k], 0.0, 2.0))
    with open(path, "w") as fh:
        fh.write("agent,time,x,y\n")
        for a, tt, x, y in rows:
            fh.write(f"{a},{float(tt)!r},{float(x)!r},{float(y)!r}\n")
    return dt, f


def test_animate_tracks_cli(tmp_path):
    import json

    from crowdsync._cli.main import main

    src = tmp_path / "tracks.csv"
    dt, f = _walkers_csv(src)
    out = tmp_path / "out"
    assert main(["animate-tracks", str(src), "--out", str(out), "--quiet"]) == 0
    for name in ("play.csv", "metrics.json", "speeds.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 100, name
    m = json.loads((out / "metrics.json").read_text())
    assert m["agents"] == 4 and m["frames"] == f and m["alive_agent_frames"] == 2 * f + 60 + 40
    table = cs.export.read_play_table(out / "play.csv")
    neutral = table["slot"] == -1
    # One neutral row per alive agent-frame, at the tracks' times.
    assert neutral.sum() == m["alive_agent_frames"]
    assert table["frame"][neutral & (table["agent"] == 3)].min() == 20
    assert table["frame"][neutral & (table["agent"] == 4)].max() == 39
    np.testing.assert_allclose(np.unique(table["time"]), np.arange(f) * dt, atol=1e-9)
    # The walker walks and the runner runs once settled (the last second).
    late = table["time"] > 3.0
    assert set(table["clip"][late & (table["agent"] == 1) & ~neutral]) <= {"walk", "slow_walk", "jog"}
    assert "walk" in set(table["clip"][late & (table["agent"] == 1)])
    assert "run" in set(table["clip"][late & (table["agent"] == 2)])
    assert m["rate_at_limit_share"] < 0.2
    # Every agent by default (1 and 2 always, 3 from frame 20, 4 up to frame 39) as BVH files
    # over the frames each is present, and one glTF file.
    assert sorted(p.name for p in out.glob("agent_*.bvh")) == [f"agent_{a}.bvh" for a in (1, 2, 3, 4)]
    assert cs.motion.read_bvh(out / "agent_3.bvh").num_frames == f - 20
    assert cs.motion.read_bvh(out / "agent_4.bvh").num_frames == 40
    assert (out / "crowd.glb").stat().st_size > 1000


def _roots_off_track(out, tracks, agent):
    m = cs.motion.read_bvh(out / f"agent_{agent}.bvh", scale=0.01, drop_tpose=False)
    col = int(np.flatnonzero(tracks.agent == agent)[0])
    present = np.flatnonzero(tracks.alive[:, col])
    assert m.num_frames == present.size
    root = np.asarray(m.positions)[:, m.joint_names.index("Hips")][:, [0, 2]]
    return np.linalg.norm(root - tracks.position[present, col], axis=-1)


@pytest.mark.parametrize("raw", [False, True])
def test_animate_tracks_exports_agents_on_their_tracks(tmp_path, raw):
    from crowdsync._cli.main import main

    src = tmp_path / "tracks.csv"
    _walkers_csv(src)
    out = tmp_path / "out"
    args = ["animate-tracks", str(src), "--out", str(out), "--quiet", "--agents", "1", "4", "--format", "bvh"]
    assert main(args + (["--raw"] if raw else [])) == 0
    assert not (out / "crowd.glb").exists()
    tracks = cs.tracks.read_tracks(src)
    for agent in (1, 4):
        off = _roots_off_track(out, tracks, agent)
        # Raw: the root is placed on the track; held feet: within --root-tolerance (5 cm).
        assert off.max() <= (1e-4 if raw else 0.05 + 1e-4), (agent, off.max())
    if not raw:
        # The walker's planted feet pull its root off the track: the tolerance is what binds.
        assert _roots_off_track(out, tracks, 1).max() > 0.03


def test_animate_tracks_export_errors(tmp_path, capsys):
    from crowdsync._cli.main import main

    src = tmp_path / "tracks.csv"
    _walkers_csv(src)
    assert main(["animate-tracks", str(src), "--format", "none", "bvh", "--out", str(tmp_path / "o")]) == 1
    assert "--format: 'none' cannot be combined with other formats, got none bvh" in capsys.readouterr().err
    assert main(["animate-tracks", str(src), "--agents", "99", "--quiet", "--out", str(tmp_path / "o")]) == 1
    assert "--agents: no agent 99 in" in capsys.readouterr().err
    assert main(["animate-tracks", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o")]) == 1
    assert "missing.csv: no such file" in capsys.readouterr().err
    assert main(["animate-tracks", str(src), "--format", "none", "--quiet", "--out", str(tmp_path / "n")]) == 0
    assert not list((tmp_path / "n").glob("*.bvh"))


def test_play_tracks_faces_the_mapped_direction_and_resets(tmp_path):
    src = tmp_path / "tracks.csv"
    dt, f = _walkers_csv(src)
    tracks = cs.tracks.read_tracks(src)
    play = cs.tracks.play_tracks(tracks)
    # Agent 1 walks along the simulator's +x: crowdsync heading π/2; agent 2 along +y: ±π.
    assert play.heading[-1, 0] == pytest.approx(math.pi / 2, abs=1e-6)
    assert abs(abs(play.heading[-1, 1]) - math.pi) < 1e-6
    # Agent 3 enters at frame 20 (reset there): standing before, walking toward -x after.
    assert (play.state[:20, 2] == 0).all() and play.heading[-1, 2] == pytest.approx(-math.pi / 2, abs=1e-6)
    # Agent 4 leaves at frame 40: reset, nothing plays after.
    assert (play.frames.clip[41:, 3] < 0).all() and (play.state[41:, 3] == 0).all()
    with pytest.raises(TypeError, match="tracks"):
        cs.tracks.play_tracks(np.zeros((3, 2)))


def test_column_pool_reuses_columns():
    pool = cs.ColumnPool(2, 4)
    spawn, despawn = pool.update([True, True, False, False])
    assert list(spawn) == [0, 1] and list(despawn) == [] and list(pool.column) == [0, 1, -1, -1]
    # Agent 0 leaves as agent 2 enters: no column is free, so 2 takes 0's (a spawn alone).
    spawn, despawn = pool.update([False, True, True, False])
    assert list(spawn) == [0] and list(despawn) == [] and list(pool.column) == [-1, 1, 0, -1]
    spawn, despawn = pool.update([False, False, True, False])
    assert list(spawn) == [] and list(despawn) == [1]
    # A column freed before this frame goes first to a newcomer.
    spawn, despawn = pool.update([False, False, False, True])
    assert list(spawn) == [1] and list(despawn) == [0]
    with pytest.raises(ValueError, match="alive: 3 agents are alive, more than the capacity of 2 columns"):
        pool.update([True, True, True, False])
    with pytest.raises(ValueError, match=r"alive: shape \(2,\) must be \(4,\)"):
        pool.update([True, True])


def test_play_tracks_steps_only_the_agents_present(tmp_path):
    # Agent 4 leaves at 2 s and agent 3 enters then: three columns for four agents.
    src = tmp_path / "tracks.csv"
    dt, f = 0.05, 60
    with open(src, "w") as fh:
        fh.write("agent,time,x,y\n")
        for k in range(f):
            t = k * dt
            fh.write(f"1,{t!r},{1.3 * t!r},0.0\n2,{t!r},5.0,{2.5 * t!r}\n")
            fh.write(f"3,{t!r},2.0,{1.0 + 0.8 * t!r}\n" if k >= 30 else f"4,{t!r},0.0,{2.0 - 0.8 * t!r}\n")
    tracks = cs.tracks.read_tracks(src)
    play = cs.tracks.play_tracks(tracks)
    assert play.controller.num_agents == 3
    assert play.frames.clip.shape[:2] == (f, 4) and play.scale.shape == (4,)
    assert (play.frames.clip[:30, 2] < 0).all() and (play.frames.neutral[:30, 2] == 0).all()
    assert (play.frames.clip[30:, 3] < 0).all() and (play.frames.neutral[30:, 3] == 0).all()
    assert (play.frames.neutral[30:, 2] + play.frames.weight[30:, 2].sum(-1) > 0.99).all()
    with pytest.raises(ValueError, match="capacity: 2 columns, but 3 agents are alive at once"):
        cs.tracks.play_tracks(tracks, capacity=2)


def _turns(play, tracks):
    both = tracks.alive[1:] & tracks.alive[:-1]
    d = np.abs(np.mod(np.diff(play.heading, axis=0) + np.pi, 2 * np.pi) - np.pi)
    return np.degrees(np.where(both, d, 0.0))


def test_characters_face_where_they_go_and_never_snap():
    # A: stands 1 s facing the file's heading (the simulator's +y), then walks along +x.
    # B: stands 1 s with no heading, then walks along -y. C: enters at 1 s walking along -x.
    dt, f = 1 / 30, 90
    rows = []
    for k in range(f):
        t = k * dt
        walk = max(0.0, t - 1.0)
        rows.append((1, t, 1.3 * walk, 0.0, math.pi / 2))
        rows.append((2, t, 5.0, -1.3 * walk, math.nan))
        if t >= 1.0:
            rows.append((3, t, 10.0 - 1.3 * (t - 1.0), 4.0, math.nan))
    a, t, x, y, h = (np.array(c) for c in zip(*rows))
    tracks = cs.tracks.tracks_from_samples(a, t, x, y, h)
    play = cs.tracks.play_tracks(tracks)
    # First frames: A faces its file heading (+y: crowdsync π), B where it will walk (-y: 0),
    # C its direction of travel (-x: -π/2).
    assert abs(abs(play.heading[0, 0]) - math.pi) < 1e-6
    assert play.heading[0, 1] == pytest.approx(0.0, abs=1e-6)
    assert play.heading[30, 2] == pytest.approx(-math.pi / 2, abs=1e-6)
    # Once walking, A turns to +x (π/2) no faster than the controller's rates allow.
    assert play.heading[-1, 0] == pytest.approx(math.pi / 2, abs=1e-3)
    turns = _turns(play, tracks)
    limit = math.degrees(4.0 * dt) + 1e-6                      # max_turn_rate 4 rad/s
    assert turns.max() <= limit and turns.max() > 0.5 * limit  # A's quarter turn at the rate limit
    # The controller alone (no plan) faces +Z until the agent moves, then snaps round.
    alone = cs.tracks.play_tracks(tracks, plan_facing=False)
    assert (_turns(alone, tracks).max(0) > 30.0).sum() >= 2


def test_plan_headings_holds_the_last_direction_while_standing():
    dt = 0.1
    # Walks +x for 1 s, stops 1 s, walks +y: the stop keeps facing +x (no file heading).
    k = np.arange(30)
    x = np.where(k < 10, 0.13 * k, 1.3)
    y = np.where(k < 20, 0.0, 0.13 * (k - 20))
    tracks = cs.tracks.tracks_from_samples(np.ones(30, np.int64), k * dt, x, y)
    plan = cs.tracks.plan_headings(tracks)
    assert plan[5, 0] == pytest.approx(math.pi / 2) and plan[15, 0] == pytest.approx(math.pi / 2)
    assert abs(abs(plan[25, 0]) - math.pi) < 1e-9

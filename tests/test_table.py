"""The play table: per agent and frame, what to play (written as CSV, read back exactly)."""

import numpy as np
import pytest

import crowdsync as cs
from crowdsync._engine.controller import LocomotionController
from crowdsync.export._table import COLUMNS

DT = 1.0 / 20
N, F = 4, 40  # the controller tests' crowd size: its compiled step is reused


@pytest.fixture(scope="module")
def played():
    lib = cs.builtin_library()
    ctl = LocomotionController(lib, N, min_dwell=0.0)
    crowd = cs.Crowd(lib, N, slots=ctl.slots)
    state, frame = crowd.init(), None
    speeds = np.array([0.0, 0.5, 1.3, 3.5])
    frames = []
    for k in range(F):
        cmds, rate = ctl.update(speeds * (k > 3), DT, frame)
        state, frame = crowd.step(state, cmds, DT, rate)
        frames.append(frame)
    return lib, frames


def test_rows_are_the_frames(played, tmp_path):
    lib, frames = played
    path = tmp_path / "play.csv"
    ids = np.array([11, 12, 13, 14])
    rows = cs.export.write_play_table(path, lib, frames, DT, agents=ids, start_time=2.0)
    t = cs.export.read_play_table(path)
    assert tuple(t) == COLUMNS and t["agent"].size == rows
    playing = sum(int((np.asarray(f.clip) >= 0).sum()) for f in frames)
    assert rows == playing + N * F                              # one neutral row per agent-frame
    for r in range(rows):
        k, i, s = int(t["frame"][r]), int(np.flatnonzero(ids == t["agent"][r])[0]), int(t["slot"][r])
        fr = frames[k]
        assert t["time"][r] == pytest.approx(2.0 + (k + 1) * DT, abs=1e-12)
        assert t["rate"][r] == float(np.asarray(fr.rate)[i])                       # exact: float32 → repr
        assert t["neutral_weight"][r] == float(np.asarray(fr.neutral)[i])
        assert t["support"][r] == cs.Phase(int(np.asarray(fr.support)[i])).name
        assert t["footsteps"][r] == int(np.asarray(fr.footsteps)[i])
        if s >= 0:
            assert t["clip"][r] == lib.names[int(np.asarray(fr.clip)[i, s])]
            assert t["motion_time"][r] == float(np.asarray(fr.motion_time)[i, s])
            assert t["weight"][r] == float(np.asarray(fr.weight)[i, s])
        else:
            assert t["clip"][r] == lib.names[lib.neutral] and t["weight"][r] == t["neutral_weight"][r]
    # Per agent-frame, the weights and the neutral's sum to 1.
    key = t["frame"] * 100 + t["agent"]
    sums = np.bincount(np.unique(key, return_inverse=True)[1], weights=t["weight"])
    np.testing.assert_allclose(sums, 1.0, atol=1e-6)
    # Something moved: several clips and footsteps appear.
    assert len(set(t["clip"])) >= 4 and (t["footsteps"] > 0).any()


def test_stacked_frames_give_the_same_table(played, tmp_path):
    lib, frames = played
    stacked = cs.Frame(*[None if getattr(frames[0], name) is None else np.stack([np.asarray(getattr(f, name)) for f in frames])
                         for name in cs.Frame._fields])
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    cs.export.write_play_table(a, lib, frames, DT)
    cs.export.write_play_table(b, lib, stacked, DT)
    assert a.read_text() == b.read_text()


def test_alive_mask_and_errors(played, tmp_path):
    lib, frames = played
    alive = np.zeros((F, N), bool)
    alive[5:, 2] = True
    path = tmp_path / "one.csv"
    cs.export.write_play_table(path, lib, frames, DT, alive=alive)
    t = cs.export.read_play_table(path)
    assert set(t["agent"].tolist()) == {2} and t["frame"].min() == 5
    with pytest.raises(ValueError, match="dt"):
        cs.export.write_play_table(path, lib, frames, 0.0)
    with pytest.raises(ValueError, match="alive"):
        cs.export.write_play_table(path, lib, frames, DT, alive=np.ones((F, N + 1), bool))
    with pytest.raises(ValueError, match="frames: an empty list"):
        cs.export.write_play_table(path, lib, [], DT)
    with pytest.raises(TypeError, match="library"):
        cs.export.write_play_table(path, None, frames, DT)
    path.write_text("agent,frame\n")
    with pytest.raises(ValueError, match="one.csv:1: header"):
        cs.export.read_play_table(path)
    path.write_text(",".join(COLUMNS) + "\n1,x,0,0,walk,0,1,1,0,DS,0\n")
    with pytest.raises(ValueError, match="one.csv:2: frame: 'x' is not a number"):
        cs.export.read_play_table(path)


def _reference_table(library, frames, dt, agents, alive, start_time) -> str:
    """The table as its first writer wrote it: csv.writer, row by row (the independent check
    of the vectorized writer, byte for byte)."""
    import csv
    import io

    from crowdsync.export._table import _PHASE_NAMES

    def field(name):
        return np.stack([np.asarray(getattr(f, name)) for f in frames])

    clip, tau, weight, rate, neutral = (field(x) for x in ("clip", "motion_time", "weight", "rate", "neutral"))
    support, steps = field("support"), field("footsteps")
    neutral_time = None if getattr(frames[0], "neutral_time", None) is None else field("neutral_time")
    names = list(library.names)
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(COLUMNS)
    for k in range(clip.shape[0]):
        t = repr(start_time + (k + 1) * dt)
        for i in np.flatnonzero(alive[k]):
            common = (repr(float(rate[k, i])), repr(float(neutral[k, i])), _PHASE_NAMES[int(support[k, i])],
                      int(steps[k, i]))
            for s in np.flatnonzero(clip[k, i] >= 0):
                w.writerow((int(agents[i]), k, t, int(s), names[int(clip[k, i, s])], repr(float(tau[k, i, s])),
                            repr(float(weight[k, i, s]))) + common)
            nt = "" if neutral_time is None else repr(float(neutral_time[k, i]))
            w.writerow((int(agents[i]), k, t, -1, names[library.neutral], nt, repr(float(neutral[k, i]))) + common)
    return buf.getvalue()


@pytest.mark.parametrize("with_neutral_time, block", [(True, 50_000), (False, 50_000), (True, 9)])
def test_the_table_is_the_row_by_row_writers_byte_for_byte(played, tmp_path, monkeypatch, with_neutral_time, block):
    """Agents in and out (a random alive mask), ids out of order, a start time and dt that
    round, every slot and the neutral row; with and without the neutral clock; a clip name
    the csv module must quote; in one block of frames and in blocks of two frames."""
    from crowdsync.export import _table

    monkeypatch.setattr(_table, "_BLOCK", block)
    lib, frames = played
    if not with_neutral_time:
        frames = [f._replace(neutral_time=None) for f in frames]
    renamed = cs.ClipLibrary([cs.make_clip("walk, fast" if c.name == "walk" else c.name, c.phases, c.durations,
                                           cyclic=c.cyclic) for c in lib.clips], neutral=lib.names[lib.neutral])
    alive = np.random.default_rng(3).random((F, N)) < 0.7
    ids = np.array([40, 7, 1000003, 12])
    path = tmp_path / "play.csv"
    rows = cs.export.write_play_table(path, renamed, frames, 1 / 30, agents=ids, alive=alive, start_time=0.1)
    want = _reference_table(renamed, frames, 1 / 30, ids, alive, 0.1)
    got = path.read_bytes().decode("utf-8")
    assert rows == want.count("\r\n") - 1
    if got != want:
        g, w = got.split("\r\n"), want.split("\r\n")
        line = next(j for j, (a, b) in enumerate(zip(g, w)) if a != b)
        raise AssertionError(f"line {line + 1}: got {g[line]!r}, want {w[line]!r}")
    assert '"walk, fast"' in got
    empty = tmp_path / "empty.csv"
    assert cs.export.write_play_table(empty, lib, frames, DT, alive=np.zeros((F, N), bool)) == 0
    assert empty.read_bytes() == (",".join(COLUMNS) + "\r\n").encode()

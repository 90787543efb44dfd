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

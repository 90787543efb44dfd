"""``crowdsync export``: the demo crowd's chosen characters as BVH and glTF files that agree."""

import numpy as np
import pytest

import crowdsync as cs
from crowdsync._cli import main as _cli

READ_BACK = 1e-3   # metres: the bound for exported poses read back
FPS = 30.0


def test_export_writes_the_chosen_characters(tmp_path, capsys):
    pytest.importorskip("pygltflib", reason='pygltflib missing: pip install -e ".[dev]"')
    from exports import world_joints

    out = tmp_path / "out"
    code = _cli.main(["export", "--crowd", "12", "--characters", "9", "0", "5", "--seconds", "1.5",
                      "--fps", str(FPS), "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out.split()
    names = ["character_0.bvh", "character_5.bvh", "character_9.bvh", "crowd.glb"]
    assert printed == [str(out / n) for n in names]
    _, _, gl = world_joints(out / "crowd.glb")
    assert sorted(gl) == ["character_0", "character_5", "character_9"]
    rig = cs.pose.make_rig_library(cs.builtin_library())
    for c in (0, 5, 9):
        m = cs.motion.read_bvh(out / f"character_{c}.bvh", scale=0.01, drop_tpose=False)
        assert m.num_frames == 45 and m.fps == FPS
        bvh = np.asarray(m.positions, np.float64)[:, [m.joint_names.index(n) for n in rig.joint_names]]
        assert np.abs(bvh - gl[f"character_{c}"]).max() <= 2 * READ_BACK
    # Different characters move differently (the crowd's random traffic and sizes).
    assert np.abs(gl["character_0"] - gl["character_5"]).max() > 0.05


def test_export_one_format(tmp_path, capsys):
    out = tmp_path / "bvh"
    assert _cli.main(["export", "--crowd", "12", "--characters", "2", "--seconds", "1.5", "--fps", str(FPS),
                      "--format", "bvh", "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["character_2.bvh"]


def test_export_holds_the_planted_feet(tmp_path, capsys):
    """The default export carries the support constraints: bones keep their lengths after
    the rotations are refitted, and the planted feet slide less than in the raw blend."""
    files = {}
    for name, extra in (("held", []), ("raw", ["--raw"])):
        out = tmp_path / name
        assert _cli.main(["export", "--crowd", "12", "--characters", "3", "--seconds", "4", "--fps", str(FPS),
                          "--format", "bvh", "--out", str(out), "--quiet"] + extra) == 0, capsys.readouterr().err
        files[name] = cs.motion.read_bvh(out / "character_3.bvh", scale=0.01, drop_tpose=False)
    held, raw = files["held"], files["raw"]
    bones = lambda m: np.linalg.norm(m.positions[:, 1:] - m.positions[:, m.parents[1:]], axis=-1)  # noqa: E731
    np.testing.assert_allclose(bones(held), bones(raw)[:1].repeat(held.num_frames, 0), atol=READ_BACK)
    feet = cs.motion.find_feet(held.joint_names, held.parents)
    slide = {k: float(cs.pose.sliding_speed(m.positions, FPS, feet, floor=0.0).speed) for k, m in files.items()}
    assert slide["held"] <= slide["raw"] + 1e-6, slide
    assert np.abs(held.positions - raw.positions).max() > 1e-3   # the stage did something


class _Terminal:
    """A stream that says it is a terminal, keeping what is written."""

    def __init__(self, tty=True):
        self.text, self.tty = "", tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return self.tty


def test_one_progress_line_over_the_stages_with_an_eta(monkeypatch):
    from crowdsync._cli.demo import progress as P

    clock = iter(float(t) for t in range(100))
    monkeypatch.setattr(P.time, "perf_counter", lambda: next(clock))
    term = _Terminal()
    bar = P.StageProgress("export", {"sync": 100, "pose": 50, "lock": 50, "write": 0}, stream=term)
    bar.update("sync", 50, 100)        # a quarter of the work after 1 s: 3 s left
    assert term.text.endswith("export sync  [" + "#" * 7 + " " * 23 + "]  25%     1 s,    3 s left")
    bar.update("sync", 100, 100)
    bar.message("a note")              # above the line, which is drawn again
    assert "\x1b[Ka note\n" in term.text and term.text.endswith("   2 s,    2 s left")
    bar.update("pose", 1, 1)
    bar.update("lock", 1, 1)
    bar.update("write", 3, 3)
    assert term.text.count("\r") == 6 and term.text.endswith("100%     5 s,    0 s left")
    bar.close()
    assert term.text.endswith("\n")
    with pytest.raises(ValueError, match="stage: expected one of"):
        bar.update("fly", 1, 1)
    # Not a terminal (a log, a pipe): no progress line, the notes only.
    log = _Terminal(tty=False)
    quiet = P.StageProgress("export", {"sync": 1}, stream=log)
    quiet.update("sync", 1, 1)
    quiet.message("a note")
    quiet.close()
    assert log.text == "a note\n"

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

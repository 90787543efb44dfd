"""``crowdsync animate-tracks`` on a messy simulator file: every treatment printed and counted, the
origin back in every file, characters facing where they go, the living population in the glTF
and (where usd-core is installed) in the USD stage."""

import csv
import json
import math

import importlib.util

import numpy as np
import pytest

import crowdsync as cs
from crowdsync._cli.main import main

FPS = 25.0
X0, Y0 = 500000.0, 5600000.0        # UTM-like: float32 steps are 3 cm and 0.5 m there
USD = importlib.util.find_spec("pxr") is not None
FORMATS = ["bvh", "gltf"] + (["usd"] if USD else [])


def _messy(path):
    """Seven agents over 4 s at 25 Hz, tab separated, 4 decimals, text ids, far coordinates:
    ped_1 walks +x; ped_2 stands 2 s facing 165 deg (the file's heading) then walks -x; ped_3
    enters at 1 s and leaves at 3 s; ped_4 jumps 50 m at 2 s; ped_5 has one sample; ped_6
    misses 1 s."""
    rows = []
    for k in range(int(4 * FPS)):
        t = k / FPS
        rows.append(("ped_1", t, 1.3 * t, 0.0, ""))
        rows.append(("ped_2", t, 5.0 - 1.2 * max(0.0, t - 2.0), 3.0, f"{math.radians(165):.4f}"))
        if 1.0 <= t < 3.0:
            rows.append(("ped_3", t, 2.0, 6.0 + 1.1 * (t - 1.0), ""))
        rows.append(("ped_4", t, 10.0 + 1.0 * t + (50.0 if t >= 2.0 else 0.0), 9.0, ""))
        if not 1.0 <= t < 2.0:
            rows.append(("ped_6", t, 20.0, 12.0 - 1.0 * t, ""))
    rows.append(("ped_5", 1.0, 30.0, 30.0, ""))
    with open(path, "w") as fh:
        fh.write("pid\tt_s\teast\tnorth\tyaw\n")
        for a, t, x, y, h in rows:
            fh.write(f"{a}\t{t:.4f}\t{X0 + x:.4f}\t{Y0 + y:.4f}\t{h}\n")


def _bvh_roots(path):
    """Root positions (x, z) in metres from a BVH's text, in float64."""
    lines = path.read_text().splitlines()
    start = lines.index("MOTION") + 3
    return np.array([[float(v) for v in line.split()[:3]] for line in lines[start:]])[:, [0, 2]] * 0.01


@pytest.fixture(scope="module")
def messy_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("messy")
    src = d / "hall.tsv"
    _messy(src)
    out = d / "out"
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["animate-tracks", str(src), "--out", str(out), "--quiet",   # every agent by default
                     "--columns", "agent=pid,time=t_s,x=east,y=north,heading=yaw", "--format", *FORMATS])
    return src, out, code, err.getvalue()


def test_every_treatment_is_printed_and_counted(messy_run):
    _, out, code, err = messy_run
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    i = m["input"]
    assert (i["agents_in_file"], i["agents"]) == (6, 7)
    assert i["teleports_split"] == 1 and i["gaps_split"] == 1 and i["one_sample_dropped"] == 1
    assert i["nonfinite_dropped"] == 0 and i["duplicates_dropped"] == 0 and i["gaps_filled"] == 0
    assert i["dt"] == pytest.approx(1 / FPS) and i["columns"]["agent"] == "pid"
    ox, oz = i["origin"]
    # The bounding box's centre in whole metres (x 0..64 with the jump, y 0..12 over X0, Y0).
    assert (ox, oz) == (X0 + 32.0, -(Y0 + 6.0))
    assert len(i["messages"]) == 3
    for line in i["messages"]:
        assert f"animate-tracks: {line}" in err
    assert "re-centred on the origin" in err
    assert m["facing"]["agents_turning_over_30deg_in_a_frame"] == 0
    assert m["facing"]["first_facing_error_p95_deg"] < 10.0


def test_the_index_and_the_origin_in_every_file(messy_run):
    src, out, _, _ = messy_run
    tracks = cs.tracks.read_tracks(src, columns="agent=pid,time=t_s,x=east,y=north,heading=yaw")
    with open(out / "agents.csv") as fh:
        index = {r["agent"]: r for r in csv.DictReader(fh)}
    assert sorted(index) == ["ped_1", "ped_2", "ped_3", "ped_4", "ped_4~2", "ped_6", "ped_6~2"]
    r = index["ped_3"]
    assert (int(r["first_frame"]), int(r["last_frame"])) == (25, 74)
    assert float(r["first_time"]) == pytest.approx(1.0) and float(r["last_time"]) == pytest.approx(2.96)
    assert r["files"] == "agent_ped_3.bvh crowd.glb" + (" crowd.usd" if USD else "")
    world = tracks.position + np.asarray(tracks.origin)
    for agent in ("ped_1", "ped_3", "ped_4~2"):
        col = int(np.flatnonzero(tracks.agent == agent)[0])
        present = np.flatnonzero(tracks.alive[:, col])
        root = _bvh_roots(out / f"agent_{agent}.bvh")
        assert root.shape[0] == present.size
        # Within the root tolerance (5 cm) of the track in world coordinates, the far origin included.
        assert np.linalg.norm(root - world[present, col], axis=-1).max() < 0.05 + 1e-3, agent
    table = cs.export.read_play_table(out / "play.csv")
    assert set(np.unique(table["agent"])) == set(range(7))        # text ids: the row of agents.csv


def test_the_gltf_hides_agents_outside_their_span(messy_run):
    pygltflib = pytest.importorskip("pygltflib")
    _, out, _, _ = messy_run
    g = pygltflib.GLTF2().load(str(out / "crowd.glb"))
    blob = g.binary_blob()

    def acc(i):
        a = g.accessors[i]
        v = g.bufferViews[a.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[a.type]
        return np.frombuffer(blob, np.float32, a.count * width, v.byteOffset + (a.byteOffset or 0)).reshape(a.count, width)

    with open(out / "agents.csv") as fh:
        index = {r["name"]: r for r in csv.DictReader(fh)}
    nodes = {n.name: i for i, n in enumerate(g.nodes)}
    m = json.loads((out / "metrics.json").read_text())
    ox, oz = m["input"]["origin"]
    anim = g.animations[0]
    scale = {ch.target.node: anim.samplers[ch.sampler] for ch in anim.channels if ch.target.path == "scale"}
    frames = m["frames"]
    for name, r in index.items():
        node = nodes[name]
        assert g.nodes[node].translation == pytest.approx([ox, 0.0, oz])
        lo, hi = int(r["first_frame"]), int(r["last_frame"]) + 1
        if lo == 0 and hi == frames:
            assert node not in scale, name
            continue
        s = scale[node]
        assert s.interpolation == "STEP"
        t, v = acc(s.input)[:, 0], acc(s.output)

        def shown(frame, t=t, v=v):
            return float(v[np.searchsorted(t, frame / FPS + 1e-6, side="right") - 1, 0])

        assert shown(lo) == 1.0 and (hi == frames or shown(hi) == 0.0), name
        assert lo == 0 or shown(lo - 1) == 0.0, name
    assert index["agent_ped_3"]["first_frame"] == "25"      # a late agent: hidden before 1 s


@pytest.mark.skipif(not USD, reason='usd-core missing: pip install -e ".[usd]"')
def test_the_usd_hides_agents_outside_their_span(messy_run):
    from pxr import Usd, UsdGeom

    _, out, _, _ = messy_run
    stage = Usd.Stage.Open(str(out / "crowd.usd"))
    m = json.loads((out / "metrics.json").read_text())
    ox, oz = m["input"]["origin"]
    frames = m["frames"]
    assert stage.GetTimeCodesPerSecond() == pytest.approx(FPS)
    with open(out / "agents.csv") as fh:
        index = {r["name"]: r for r in csv.DictReader(fh)}
    # A name USD does not take ("agent_ped_4~2") is the prim's displayName ("agent_ped_4_2" its path).
    prims = {p.GetDisplayName() or p.GetName(): p for p in stage.GetPrimAtPath("/Crowd").GetChildren()}
    assert sorted(prims) == sorted(index)
    assert prims["agent_ped_4~2"].GetName() == "agent_ped_4_2"
    for name, r in index.items():
        prim = prims[name]
        # The far origin in float64 on each character's root transform.
        assert tuple(prim.GetAttribute("xformOp:translate").Get()) == (ox, 0.0, oz)
        lo, hi = int(r["first_frame"]), int(r["last_frame"]) + 1
        seen = [UsdGeom.Imageable(prim).ComputeVisibility(Usd.TimeCode(k)) == "inherited" for k in range(frames)]
        assert seen == [lo <= k < hi for k in range(frames)], name
    assert index["agent_ped_3"]["first_frame"] == "25"      # a late agent: invisible before 1 s


def test_a_dt_that_leaves_agents_absent_is_refused(tmp_path, capsys):
    src = tmp_path / "t.csv"
    src.write_text("agent,time,x,y\n" + "".join(f"{a},{k / 30:.4f},{1.3 * k / 30:.4f},{a}\n"
                                                for k in range(30) for a in (1, 2)))
    assert main(["animate-tracks", str(src), "--dt", "1/60", "--out", str(tmp_path / "o"), "--quiet"]) == 1
    e = capsys.readouterr().err
    assert "dt: 0.0166667 s (given) leaves 2 agent(s) absent on 1 of every 2 frames" in e
    assert len(e.strip().splitlines()) == 1


def test_parquet_without_pyarrow_is_refused_early(tmp_path, capsys, monkeypatch):
    import sys

    f = tmp_path / "t.parquet"
    f.write_bytes(b"PAR1")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    assert main(["animate-tracks", str(f), "--out", str(tmp_path / "o")]) == 1
    assert 'reading Parquet needs pyarrow: pip install "crowdsync[parquet]"' in capsys.readouterr().err


def test_the_written_files_are_listed_in_one_short_line():
    """A crowd's BVH files as their count, first and last (1 459 names made a 20 kB line)."""
    import pathlib

    from crowdsync._cli.tracks import _listing

    many = [pathlib.Path(f"out/agent_{i}.bvh") for i in range(1459)] + [pathlib.Path("out/crowd.glb"),
                                                                       pathlib.Path("out/agents.csv")]
    assert _listing(many) == "1459 BVH files (agent_0.bvh ... agent_1458.bvh) crowd.glb agents.csv"
    few = [pathlib.Path("agent_3.bvh"), pathlib.Path("agent_9.bvh"), pathlib.Path("agents.csv")]
    assert _listing(few) == "agent_3.bvh agent_9.bvh agents.csv"

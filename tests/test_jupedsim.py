"""examples/jupedsim_crowd.py: JuPedSim pedestrians animated by the controller and the crowd.

Skips where jupedsim (``jupedsim<2``) is not installed.
"""

import json
import math
import os
import pathlib
import subprocess
import sys

import pytest

jupedsim = pytest.importorskip(
    "jupedsim", reason="jupedsim is not installed: pip install --no-deps 'jupedsim<2' shapely deprecated")

pytestmark = pytest.mark.heavy  # CI's heavy lane

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "jupedsim_crowd.py"


def _numbers(obj, path="metrics"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def test_jupedsim_crowd_small(tmp_path):
    if int(jupedsim.__version__.split(".")[0]) >= 2:
        pytest.skip(f"the example needs jupedsim<2 (1.x API), found {jupedsim.__version__}")
    env = dict(os.environ)  # (with the session's JAX compilation cache: tests/conftest.py)
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, str(EXAMPLE), "--agents", "24", "--seconds", "6", "--sample", "6",
                        "--out", str(out), "--quiet"], capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("metrics.json", "feet.png", "skating.png", "speeds.png", "tracks.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 1000, name
    m = json.loads((out / "metrics.json").read_text())
    for path, v in _numbers(m):
        assert math.isfinite(v), path
    assert m["agents"] == 24 and m["frames"] == 300
    c = m["controller"]
    assert c["starts_per_agent_second"] < 2.0
    assert 0.5 - 1e-6 <= c["rate_min"] <= c["rate_max"] <= 2.0 + 1e-6
    walking = sum(v for k, v in c["state_share"].items() if "walk" in k)
    assert walking > 0.2                                  # pedestrians mostly walk
    for track in ("smoothed_tracks", "raw_tracks"):
        for version in ("sync", "naive"):
            assert 0.0 <= m["skating"][track][version]["ratio_mean"] <= 1.0
    assert "foot skating" in r.stdout and "controller" in r.stdout
    # The constraint stage on both tracks: every version measured, the locks on top of the raw.
    for track in ("smoothed_tracks", "raw_tracks"):
        rows = m["constraints"][track]
        for lock, raw in (("synchronized + support lock", "synchronized raw"),
                          ("naive + contact lock", "naive raw")):
            for key in ("ratio_y0", "ratio_window"):
                assert 0.0 <= rows[lock][key] <= rows[raw][key] <= 1.0, (track, lock, key)
            assert 0 <= rows[lock]["pops"] <= rows[lock]["releases"]
            assert rows[lock]["locked_foot_frames"] > 0
            assert 0.0 <= rows[lock]["slide_cm_s"] < rows[raw]["slide_cm_s"]
    assert "synchronized + support lock" in r.stdout and "naive + contact lock" in r.stdout


def test_living_hall_recycles_columns_without_recompiling():
    """Agents enter and leave the example's hall: one column per live agent, nothing recompiles."""
    import importlib.util

    import numpy as np

    if int(jupedsim.__version__.split(".")[0]) >= 2:
        pytest.skip(f"the example needs jupedsim<2 (1.x API), found {jupedsim.__version__}")
    spec = importlib.util.spec_from_file_location("jupedsim_crowd", EXAMPLE)
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    sim = ex.simulate_living(14.0, 25.0, 3, inflow=4.0, progress=False)
    alive = sim["alive"]
    assert alive.shape[1] > 8 and alive.sum(axis=1).max() > alive[0].sum()      # agents arrive
    cap = sim["peak"]
    anim = ex.animate_living(sim, 25.0, capacity=cap, progress=False)
    assert anim["recompiles"] == 0
    col = anim["column"]
    assert (col[alive] >= 0).all() and (col[~alive] == -1).all() and col.max() < cap
    for k in range(alive.shape[0]):                 # one agent per column at a time
        used = col[k][col[k] >= 0]
        assert used.size == np.unique(used).size
    plays = (anim["clip"] >= 0).any(-1) | (anim["neutral"] > 0)          # [M, F]
    assert plays.T[alive].mean() > 0.99 and not (anim["clip"].transpose(1, 0, 2)[~alive] >= 0).any()


def test_simulator_crowd_faces_where_it_goes(tmp_path):
    """JuPedSim agents written as a simulator would (4-decimal times, orientations as headings)
    are read on the 25 Hz grid and face where they walk: no turn above 30 deg in a frame."""
    import importlib.util

    import numpy as np

    import crowdsync as cs
    from crowdsync._cli.tracks import _facing

    if int(jupedsim.__version__.split(".")[0]) >= 2:
        pytest.skip(f"the example needs jupedsim<2 (1.x API), found {jupedsim.__version__}")
    spec = importlib.util.spec_from_file_location("jupedsim_crowd", EXAMPLE)
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    fps = 25.0
    sim = ex.simulate_living(12.0, fps, 5, inflow=4.0, progress=False)
    src = tmp_path / "hall.csv"
    with open(src, "w") as fh:
        fh.write("agent,time,x,y,heading\n")
        for k, i in zip(*np.nonzero(sim["alive"])):
            p, h = sim["pos"][k, i], sim["heading"][k, i]
            fh.write(f"ped_{i},{k / fps:.4f},{p[0]:.4f},{p[1]:.4f},{h:.4f}\n")
    tracks = cs.tracks.read_tracks(src)
    assert tracks.dt == pytest.approx(1 / fps) and tracks.report.teleports_split == 0
    assert tracks.num_agents == sim["alive"].shape[1] > 5
    late = np.argmax(tracks.alive, 0) > 0
    assert late.sum() > 3                                  # agents enter during the run
    planned = _facing(tracks, cs.tracks.play_tracks(tracks))
    assert planned["agents_turning_over_30deg_in_a_frame"] == 0, planned
    assert planned["first_facing_error_p95_deg"] < 20.0, planned
    alone = _facing(tracks, cs.tracks.play_tracks(tracks, plan_facing=False))
    assert alone["agents_turning_over_30deg_in_a_frame"] > 0      # what the plan prevents

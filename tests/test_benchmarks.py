"""Every benchmark script's ``--quick`` smoke run, and the benchmark engines' ``--check``.

Each script runs as the user runs it (``python benchmarks/NAME.py --quick``), in a subprocess
from the repository root; no test imports a benchmark module here. A script is a file of
benchmarks/ with an ``if __name__ == "__main__":`` block; each one needs a ``--quick`` (the
smallest sizes that still run every part it can) and a row in :data:`RUNS`, so that none
breaks unseen. The runs share the suite's JAX compilation cache (tests/conftest.py).
"""

from __future__ import annotations

import importlib.util
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"

# script -> (extra arguments, {"mocap", "jupedsim", "numba", "usd", "bpy"}: what it needs). "{tmp}" is the
# test's folder. Scripts needing JuPedSim, numba or bpy run in the heavy lane (.ci/run).
RUNS = {
    "anchors": ([], {"numba"}),
    "bone_lengths": (["--out", "{tmp}"], set()),
    "claims": ([], set()),
    "cold_start": ([], set()),
    "constraints": (["--out", "{tmp}"], set()),
    "constraints --quality": (["--quality", "--out", "{tmp}"], {"mocap"}),
    "contacts": (["--out", "{tmp}/contacts.json"], {"mocap"}),
    "controller_tracks": (["--json", "{tmp}/tracks.json"], {"jupedsim"}),
    "controller_tracks --living": (["--living", "--json", "{tmp}/living.json"], {"jupedsim"}),
    "controller_tracks --stride": (["--stride", "--json", "{tmp}/stride.json"], {"jupedsim"}),
    "crowd_budget": (["--out", "{tmp}/crowd_budget.json"], set()),
    "events": ([], set()),
    "export_hall": (["--json", "{tmp}/hall.json"], {"jupedsim"}),
    "population": ([], set()),
    "pose_stage": ([], set()),
    "profile_frame": ([], set()),
    "quat_blend": ([], set()),
    "refine": (["--out", "{tmp}"], {"mocap"}),
    "sharding": (["--out", "{tmp}/sharding.json"], set()),
    "soak": (["--json", "{tmp}/soak.json", "--quiet"], set()),
    "tracks_files": (["--json", "{tmp}/tracks_files.json"], {"jupedsim"}),
    "warp": (["--out", "{tmp}/warp.json"], set()),
    "warp_rates": ([], {"mocap"}),
    "usd_import": (["--json", "{tmp}/usd_import.json"], {"usd", "bpy"}),
}
# Scripts whose --quick run another test makes (with assertions on what it writes).
ELSEWHERE = {"foot_skating": "tests/test_baselines.py::test_foot_skating_quick_writes_finite_figures"}


def scripts() -> set[str]:
    return {p.stem for p in BENCH.glob("*.py") if 'if __name__ == "__main__":' in p.read_text()}


def _param(name):
    marks = [pytest.mark.xdist_group(f"benchmark {name}")]  # spread over the workers
    if RUNS[name][1] & {"jupedsim", "numba", "bpy"}:
        marks.append(pytest.mark.heavy)
    return pytest.param(name, marks=marks, id=name.replace(" --", "-"))


def _run(args, tmp_path, timeout=900):
    from conftest import MOCAP

    # PYTHONPATH: this checkout's crowdsync, whatever the environment installed.
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, CROWDSYNC_MOCAP=str(MOCAP), PYTHONPATH=path)
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=env)


def test_every_script_has_a_quick_run():
    assert scripts() == {n.split()[0] for n in RUNS} | set(ELSEWHERE), "add the script to RUNS (and a --quick)"
    for name in scripts():
        assert '"--quick"' in (BENCH / f"{name}.py").read_text(), f"benchmarks/{name}.py has no --quick"


@pytest.mark.parametrize("name", [_param(n) for n in RUNS])
def test_quick_run(name, tmp_path, request):
    extra, needs = RUNS[name]
    if "mocap" in needs:
        request.getfixturevalue("mocap_dir")
    if "jupedsim" in needs and importlib.util.find_spec("jupedsim") is None:
        pytest.skip("jupedsim is not installed (.ci/run installs it: pip install --no-deps 'jupedsim<2')")
    if "usd" in needs and importlib.util.find_spec("pxr") is None:
        pytest.skip('usd-core is not installed: pip install -e ".[usd]"')
    script = BENCH / f"{name.split()[0]}.py"
    r = _run([str(script), "--quick", *(a.replace("{tmp}", str(tmp_path)) for a in extra)], tmp_path)
    assert r.returncode == 0, f"{script.name} --quick {' '.join(extra)} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert r.stdout.strip(), f"{script.name} --quick printed nothing"


@pytest.mark.heavy
@pytest.mark.xdist_group("benchmark crowd_budget --check")
def test_crowd_budget_check_agrees_with_the_reference(tmp_path):
    """``crowd_budget.py --check``: the baselines' tables, supports and flags against the
    plain-Python reference (numba compiles the event-driven baseline: a minute or two)."""
    if importlib.util.find_spec("numba") is None:
        pytest.skip('numba is not installed: pip install -e ".[bench]" (.ci/run installs it)')
    r = _run([str(BENCH / "crowd_budget.py"), "--check"], tmp_path, timeout=1200)
    assert r.returncode == 0, f"crowd_budget.py --check failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"

"""The benchmarks say in one line what is missing and how to get it (a capture, numba)."""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"

NO_NUMBA = """
import runpy, sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ModuleNotFoundError("No module named 'numba'")
        return None
sys.meta_path.insert(0, _Block())
sys.argv = [{script!r}, *{args!r}]
runpy.run_path({script!r}, run_name="__main__")
"""


def _run(args, timeout=600):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def test_missing_capture_names_the_database_and_the_readme(tmp_path):
    r = _run([str(BENCH / "contacts.py"), "--mocap", str(tmp_path / "nowhere")])
    assert r.returncode != 0
    err = r.stderr.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    for word in ("missing clip", "nowhere/cmu_mb2/", "mocap.cs.cmu.edu", "cgspeed", "docs/pages/guide/data.md",
                 "--mocap DIR", "CROWDSYNC_MOCAP"):
        assert word in err, (word, err)


def test_crowd_budget_without_numba_says_how_to_install_it(tmp_path):
    script = str(BENCH / "crowd_budget.py")
    out = tmp_path / "budget.json"
    r = _run(["-c", NO_NUMBA.format(script=script, args=["--quick", "--methods", "clock", "--pose-n", "0",
                                                          "--out", str(out)])])
    assert r.returncode == 0, r.stderr[-2000:]
    said = [line for line in r.stderr.splitlines() if "numba" in line]
    assert said == ['numba is not installed, so the clock and pose anchors are skipped: '
                    'pip install -e ".[bench]" installs it'], r.stderr
    assert out.read_text().strip() == "[]"
    r = _run(["-c", NO_NUMBA.format(script=script, args=["--check"])])
    assert r.returncode == 1 and r.stderr.strip().endswith('pip install -e ".[bench]"'), r.stderr


def test_crowd_budget_without_the_compiled_frame_says_why(tmp_path):
    out = tmp_path / "budget.json"
    r = subprocess.run([sys.executable, str(BENCH / "crowd_budget.py"), "--quick", "--methods", "fast",
                        "--pose-n", "0", "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env=dict(os.environ, CROWDSYNC_FAST="0"))
    assert r.returncode == 0, r.stderr[-2000:]
    said = [line for line in r.stderr.splitlines() if "compiled CPU frame" in line]
    assert said == ["the compiled CPU frame is not available, so 'fast' is skipped: "
                    "turned off (CROWDSYNC_FAST=0)"], r.stderr
    assert out.read_text().strip() == "[]"

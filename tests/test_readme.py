"""Every fenced ``python`` block of README.md runs as pasted, in a fresh interpreter.

A block that reads a motion-capture file by name (``cs.motion.read_bvh("02_01.bvh")``) runs in a
folder holding that file from the shared CMU captures (the ``mocap_dir`` fixture; skipped
with a message where they are absent), as a user who downloaded it would run it.
"""

import pathlib
import re
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.S | re.M)


def blocks(kind: str = "python") -> list[tuple[int, str]]:
    """``(line number, code)`` of each fenced block of ``kind`` in README.md."""
    text = README.read_text()
    return [(text[:m.start()].count("\n") + 1, m.group(2)) for m in FENCE.finditer(text)
            if m.group(1) == kind]


def test_readme_has_the_snippets_it_promises():
    found = blocks()
    assert len(found) >= 3, found
    # The quick start builds its own command mask (the NameError of issue 13).
    assert any("crowd.commands(start=start" in code for _, code in found)


@pytest.mark.slow
@pytest.mark.parametrize("line, code", blocks(), ids=[f"line{n}" for n, _ in blocks()])
def test_readme_python_block_runs(line, code, tmp_path, request):
    files = sorted(set(re.findall(r"read_bvh\(\"([^\"]+)\"\)", code)))
    if files:
        mocap = request.getfixturevalue("mocap_dir")
        for name in files:
            found = [mocap / "cmu_mb2" / name] if (mocap / "cmu_mb2" / name).is_file() else \
                sorted(mocap.rglob(name))
            assert found, f"README line {line} reads {name}, which is not among the shared captures"
            shutil.copy(found[0], tmp_path / name)
    (tmp_path / "snippet.py").write_text(code)
    r = subprocess.run([sys.executable, "snippet.py"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=1200)
    assert r.returncode == 0, f"README line {line}:\n{r.stderr[-3000:]}"
    assert r.stdout.strip(), f"README line {line} printed nothing"

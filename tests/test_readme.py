"""Every example of README.md (and of the documentation pages) runs as pasted, from an empty folder.

- Every fenced ``python`` block of README.md and of ``docs/pages/**/*.md`` runs in a fresh
  interpreter, in an empty temporary folder (the samples it reads ship with the package:
  ``cs.samples.path(...)``), and must print something.
- Every ``crowdsync ...`` line of README.md's ``bash`` blocks (a line, or the part of a line
  after ``&&``) runs in README order in one empty temporary folder, as a user pasting them
  one after the other (``crowdsync samples`` first puts ``walk.bvh`` and ``tracks.csv``
  there), and must exit 0 and write what it says. Lines are run as written with one
  exception, :data:`SUBSTITUTIONS`: the bare ``crowdsync demo`` of the first line runs with
  a small crowd, because at its default size (1 000 characters, 10 s, a report with a GIF)
  it takes 30-100 s on the 2-core CI machine; ``CROWDSYNC_README_FULL=1`` runs it exactly as
  written. ``pip`` and ``python`` lines are not run (the test runs in the installed
  package; the test suite does not run itself).
"""

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOC_PAGES = sorted((ROOT / "docs" / "pages").rglob("*.md"))
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.S | re.M)

SUBSTITUTIONS = {
    "crowdsync demo": "crowdsync demo --crowd 50 --seconds 2 --sample 4 --preview 0 --quiet",
}
"""README shell line -> what the test runs instead (and why: see the module docstring)."""

EXPECTED_FILES = {  # what a README line says it writes, relative to the folder it runs in
    "crowdsync samples": ["walk.bvh", "tracks.csv", "SAMPLES.md"],
    "crowdsync demo": ["crowdsync-report/index.html", "crowdsync-report/metrics.json"],
    "crowdsync phases walk.bvh": ["walk.png"],
    "crowdsync animate-tracks": ["my-crowd/play.csv", "my-crowd/metrics.json", "my-crowd/crowd.glb"],
    "crowdsync export": ["crowd-anim/character_0.bvh", "crowd-anim/character_9.bvh", "crowd-anim/crowd.glb"],
}


def blocks(kind: str = "python", path: pathlib.Path = README) -> list[tuple[int, str]]:
    """``(line number, code)`` of each fenced block of ``kind`` in a Markdown file."""
    text = path.read_text(encoding="utf-8")
    return [(text[:m.start()].count("\n") + 1, m.group(2)) for m in FENCE.finditer(text)
            if m.group(1) == kind]


def python_blocks() -> list[tuple[str, str]]:
    """``(where, code)`` of every Python block of the README and the documentation pages."""
    out = []
    for path in [README, *DOC_PAGES]:
        name = path.relative_to(ROOT).as_posix()
        out += [(f"{name}:{line}", code) for line, code in blocks("python", path)]
    return out


def shell_lines() -> list[tuple[int, str]]:
    """``(README line, command)`` of every ``crowdsync ...`` command in README's bash blocks."""
    out = []
    for start, code in blocks("bash"):
        for k, line in enumerate(code.splitlines()):
            line = line.split("  #")[0].strip()
            for part in (p.strip() for p in line.split("&&")):
                if part.startswith("crowdsync ") or part == "crowdsync":
                    out.append((start + 1 + k, part))
    return out


def test_readme_has_the_snippets_it_promises():
    found = blocks()
    assert len(found) >= 3, found
    # The quick start builds its own command mask (the NameError of issue 13).
    assert any("crowd.commands(start=start" in code for _, code in found)
    commands = [cmd for _, cmd in shell_lines()]
    # The two commands of the first lines, and the sample files before the lines that read them.
    text = README.read_text(encoding="utf-8").splitlines()
    assert "pip install -e ." in "\n".join(text[:6]) and "crowdsync demo" in "\n".join(text[:6])
    assert "python -m pytest" in "\n".join(text[:6])
    first_sample = commands.index("crowdsync samples")
    for i, cmd in enumerate(commands):
        if "walk.bvh" in cmd.split() or "tracks.csv" in cmd.split():
            assert i > first_sample, cmd
    # The examples use the namespaces, not the deprecated top-level names.
    import crowdsync

    for where, code in python_blocks():
        for name in re.findall(r"\bcs\.(\w+)", code):
            assert name in dir(crowdsync), f"{where}: cs.{name} is not a top-level name"


def test_readme_stays_a_guide():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert 200 <= lines <= 360, lines
    for link in re.findall(r"\]\(([^)#]+)\)", README.read_text(encoding="utf-8")):
        if "://" not in link:
            assert (ROOT / link).exists(), link


@pytest.mark.slow
@pytest.mark.parametrize("where, code", python_blocks(), ids=[w for w, _ in python_blocks()])
def test_python_block_runs(where, code, tmp_path):
    (tmp_path / "snippet.py").write_text(code)
    r = subprocess.run([sys.executable, "snippet.py"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=1200)
    assert r.returncode == 0, f"{where}:\n{r.stderr[-3000:]}"
    assert r.stdout.strip(), f"{where} printed nothing"


@pytest.mark.slow
def test_readme_shell_lines_run_in_order(tmp_path):
    full = os.environ.get("CROWDSYNC_README_FULL") == "1"
    ran = []
    for line, cmd in shell_lines():
        run = cmd if full else SUBSTITUTIONS.get(cmd, cmd)
        argv = shlex.split(run)
        assert argv[0] == "crowdsync"
        r = subprocess.run([sys.executable, "-m", "crowdsync", *argv[1:]], cwd=tmp_path,
                           capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, f"README line {line}: {run}\n{r.stderr[-3000:]}"
        for prefix, files in EXPECTED_FILES.items():
            if cmd.startswith(prefix):
                missing = [f for f in files if not (tmp_path / f).is_file()]
                assert not missing, f"README line {line}: {run} did not write {missing}"
        ran.append(cmd)
    assert {"crowdsync samples", "crowdsync demo"} <= set(ran), ran
    assert any(c.startswith("crowdsync animate-tracks tracks.csv") for c in ran), ran
    assert any(c.startswith("crowdsync phases walk.bvh") for c in ran), ran

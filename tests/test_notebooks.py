"""The notebooks run from top to bottom, are saved with their (small) outputs and use the public API.

They are executed with nbclient in a ``python3`` kernel. jupyter_client starts a kernel
spec whose command is ``python`` with the interpreter running the tests
(``sys.executable``), and ipykernel provides that spec even where none is installed, so the
kernel is this venv's Python; the first cell run checks it. Where no kernel can be started
at all (ipykernel or nbclient missing), the notebook's code cells are concatenated into a
script and run with ``sys.executable`` in a subprocess instead, which checks the same code.
"""

import os
import pathlib
import re
import subprocess
import sys

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
PRIVATE = re.compile(r"crowdsync\._|from\s+crowdsync\s+import\s+_|from\s+\.")


def test_three_notebooks():
    assert [p.stem for p in NOTEBOOKS] == ["01_phase_algebra", "02_two_motions", "03_crowd_budget"]


MAX_BYTES = 400_000
"""A notebook's size with its stored outputs (figures are saved at 60 dpi)."""


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_saved_with_small_outputs_and_public_api_only(path):
    """Stored as run top to bottom (``notebooks/README.md`` says how), without errors or local paths."""
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and any(c.cell_type == "markdown" for c in nb.cells)
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), path.name
    for c in code:
        assert not PRIVATE.search(c.source), c.source
        for o in c.outputs:
            assert o.output_type != "error", (path.name, o)
            text = o.get("text", "") + str(o.get("data", {}).get("text/plain", ""))
            assert not re.search(r"/(work|tmp|root|home)/", text), (path.name, text[:200])
    assert any("image/png" in o.get("data", {}) for c in code for o in c.outputs), path.name
    assert path.stat().st_size < MAX_BYTES, (path.name, path.stat().st_size)
    assert "import crowdsync as cs" in code[0].source or any("import crowdsync as cs" in c.source for c in code)


def test_the_constraint_stage_is_described_as_it_is():
    """02 once ended saying crowdsync had no support constraints; it has them."""
    nb = nbformat.read(ROOT / "notebooks" / "02_two_motions.ipynb", as_version=4)
    text = "\n".join(c.source for c in nb.cells)
    assert "does not have yet" not in text and "apply_support_constraints" in text
    assert "cs.pose.constrain_clip(" in text


def _env(tmp_path_factory):
    env = dict(os.environ)  # (with the session's JAX compilation cache: tests/conftest.py)
    env.pop("MPLBACKEND", None)    # the kernel's inline backend captures the figures
    return env


def _run_as_script(nb, path, tmp_path, env):
    lines = ["import matplotlib", "matplotlib.use('Agg')"]
    for c in nb.cells:
        if c.cell_type == "code":
            lines.append("\n".join(ln for ln in c.source.splitlines() if not ln.lstrip().startswith(("%", "!"))))
    script = tmp_path / f"{path.stem}.py"
    script.write_text("\n\n".join(lines) + "\n")
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env={**env, "MPLBACKEND": "Agg"},
                       capture_output=True,
                       text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-4000:]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, tmp_path_factory, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    env = _env(tmp_path_factory)
    try:
        import nbclient
        from jupyter_client.kernelspec import NoSuchKernel
    except ImportError:
        return _run_as_script(nb, path, tmp_path, env)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("MPLBACKEND", raising=False)
    probe = nbformat.v4.new_code_cell("import sys; print(sys.executable)")
    nb.cells.insert(0, probe)
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=900,
                                     resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except NoSuchKernel:
        nb.cells.pop(0)
        return _run_as_script(nb, path, tmp_path, env)
    out = "".join(o.get("text", "") for o in nb.cells[0].outputs)
    assert pathlib.Path(out.strip()).resolve() == pathlib.Path(sys.executable).resolve(), out
    for c in nb.cells:
        for o in c.get("outputs", []):
            assert o.get("output_type") != "error", o
    figures = sum(1 for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {}))
    assert figures >= 1, path.name

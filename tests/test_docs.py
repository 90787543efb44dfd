"""The documentation site builds with warnings as errors, and its API pages list every public name.

The build needs the ``docs`` extra (``pip install -e ".[docs]"``: MkDocs and mkdocstrings);
without it the build test skips with a message. The API pages are written by
``docs/api_pages.py`` from the package's faces; the page check needs nothing installed.
"""

import ast
import importlib.util
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_api_pages_are_current():
    r = subprocess.run([sys.executable, str(DOCS / "api_pages.py"), "--check"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_api_page_names_every_top_level_name():
    tree = ast.parse((ROOT / "crowdsync" / "__init__.pyi").read_text(encoding="utf-8"))
    names = {a.asname or a.name for node in tree.body if isinstance(node, ast.ImportFrom)
             for a in node.names if node.module}  # `from . import motion` is a namespace: its own page
    page = (DOCS / "pages" / "api" / "crowdsync.md").read_text(encoding="utf-8")
    missing = sorted(n for n in names if f"::: crowdsync.{n}\n" not in page)
    assert not missing and len(names) >= 45, missing


def test_every_page_is_in_the_navigation():
    nav = (DOCS / "mkdocs.yml").read_text(encoding="utf-8")
    pages = sorted(p.relative_to(DOCS / "pages").as_posix() for p in (DOCS / "pages").rglob("*.md"))
    assert pages and [p for p in pages if p not in nav] == []


@pytest.mark.slow
def test_docs_build_strictly(tmp_path):
    if any(importlib.util.find_spec(m) is None for m in ("mkdocs", "mkdocstrings_handlers")):
        pytest.skip('the docs extra is not installed (pip install -e ".[docs]")')
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(DOCS / "mkdocs.yml"),
                        "--site-dir", str(site)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-4000:]
    api = (site / "api" / "crowdsync" / "index.html").read_text(encoding="utf-8")
    for name in ("crowdsync.Crowd", "crowdsync.synchronize", "crowdsync.Phase", "crowdsync.Frame"):
        assert f'id="{name}"' in api, name
    motion = (site / "api" / "motion" / "index.html").read_text(encoding="utf-8")
    assert 'id="crowdsync.motion.read_bvh"' in motion


@pytest.mark.slow
def test_readme_picture_shows_what_its_caption_says(tmp_path):
    """The README's picture (examples/readme_picture.py): a naive crossfade of the walk and the hop
    combines RS with LS (ERR) somewhere, and crowdsync's timeline holds an element and never shows ERR."""
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import readme_picture
    finally:
        sys.path.pop(0)
    import numpy as np

    import crowdsync as cs

    assert readme_picture.main([str(tmp_path / "walk_hop.png")]) == 0
    assert (tmp_path / "walk_hop.png").stat().st_size > 5000
    lib, tl, starts = readme_picture.scene()
    naive = readme_picture.naive_support(lib, tl, starts)
    assert (naive == int(cs.Phase.ERR)).any()
    assert not (np.asarray(tl.support) == int(cs.Phase.ERR)).any()
    assert np.asarray(tl.step_held).any()

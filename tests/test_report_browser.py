"""The demo report as a browser shows it: headless Chromium screenshots ``index.html``.

Skips where no Chromium binary is installed (Debian: ``apt-get install chromium``).
"""

import pathlib
import shutil
import subprocess

import numpy as np
import pytest
from test_cli import demo_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or (
    "/usr/bin/chromium" if pathlib.Path("/usr/bin/chromium").exists() else None)
pytestmark = [pytest.mark.heavy,  # CI's heavy lane, once .ci/run has installed Chromium
              pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)")]


def _screenshot(page: pathlib.Path, tmp: pathlib.Path) -> np.ndarray:
    from PIL import Image

    out = tmp / f"{page.parent.name}.png"
    profile = tmp / f"profile-{page.parent.name}"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", f"--screenshot={out}", "--window-size=1200,2000",
           page.resolve().as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert out.is_file(), r.stderr[-2000:]
    with Image.open(out) as im:
        return np.asarray(im.convert("RGB")).astype(np.int16)


def _colourful(img: np.ndarray) -> np.ndarray:
    """Pixels with a clear hue (plot lines, bars, phase boxes), not text or white paper."""
    return (img.max(axis=-1) - img.min(axis=-1)) > 60


def test_report_shows_its_plots(tmp_path_factory, tmp_path):
    out, _, _ = demo_report(tmp_path_factory)
    img = _screenshot(out / "index.html", tmp_path)
    assert img.shape[:2] == (2000, 1200)
    below_table = img[700:]                       # the figures come after the metrics table
    colour = _colourful(below_table)
    assert colour.mean() > 0.01, colour.mean()
    assert len(np.unique(below_table.reshape(-1, 3), axis=0)) > 500
    assert (below_table.sum(-1) < 3 * 250).mean() > 0.05          # not a blank white page

    # Control: the same page without its images shows no plots.
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(out / "index.html", bare / "index.html")
    img = _screenshot(bare / "index.html", tmp_path)
    assert _colourful(img[700:]).mean() < 0.002

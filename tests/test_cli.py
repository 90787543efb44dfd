"""The ``crowdsync`` command line: demo report, phases, bench, help and one-line errors.

The demo, phases and bench run as the user runs them, in a subprocess
(``python -m crowdsync._cli.main``), with strict numerics and the test session's JAX
compilation cache; help and usage errors run in-process.
"""

import fcntl
import html.parser
import json
import math
import os
import pathlib
import subprocess
import sys

import pytest

from crowdsync._cli import main as _cli

REPORT_FILES = ("index.html", "metrics.json", "timeline.png", "warp.png", "footprints.png",
                "feet.png", "skating.png", "delays.png", "preview.gif")


def _env(tmp_path_factory):
    # (JAX_COMPILATION_CACHE_DIR: the session's cache, which tests/conftest.py sets.)
    return dict(os.environ, JAX_NUMPY_RANK_PROMOTION="raise", JAX_NUMPY_DTYPE_PROMOTION="strict")


def _run(args, env, timeout=900):
    return subprocess.run([sys.executable, "-m", "crowdsync._cli.main", *args], capture_output=True,
                          text=True, env=env, timeout=timeout)


def demo_report(tmp_path_factory):
    """``crowdsync demo --characters 50 --seconds 2`` once per session (shared by modules, and
    by pytest-xdist's workers: the first to ask makes it while the other waits)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's folder, above each worker's own
    out = base / "demo_report"
    done = out / "stdout.txt"
    with open(base / "demo_report.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            r = _run(["demo", "--characters", "50", "--seconds", "2", "--out", str(out), "--sample", "8",
                      "--preview", "2", "--seed", "3"], _env(tmp_path_factory))
            assert r.returncode == 0, r.stderr
            (out / "stderr.txt").write_text(r.stderr)
            done.write_text(r.stdout)
    return out, done.read_text(), (out / "stderr.txt").read_text()


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    return demo_report(tmp_path_factory)


def _numbers(obj, path="metrics"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def test_demo_writes_every_report_file(report):
    out, stdout, stderr = report
    from PIL import Image

    for name in REPORT_FILES:
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0, name
    for name in REPORT_FILES[2:]:
        with Image.open(out / name) as im:
            im.verify()
    with Image.open(out / "preview.gif") as im:
        assert im.n_frames >= 10
    m = json.loads((out / "metrics.json").read_text())
    nums = list(_numbers(m))
    assert len(nums) > 30
    for path, v in nums:
        assert math.isfinite(v), path
    assert m["characters"] == 50 and m["frames"] == 120 and m["fps"] == 60
    assert m["ms_per_frame"]["median"] > 0 and m["compile_s"] > 0
    assert 0.0 <= m["skating"]["sync"]["ratio_mean"] <= 1.0
    assert 0.0 <= m["skating"]["naive"]["ratio_mean"] <= 1.0
    assert m["counts"]["starts"] > 0 and m["counts"]["joins"] > 0
    # Synchronization never blends a right-foot support with a left-foot one.
    assert m["incompatible_blend_frames"]["sync"] == 0.0
    # The summary gives every figure the brief asks for; progress went to stderr.
    for word in ("ms per frame", "compile", "skating", "sliding", "start delays", "median", "p95",
                 "dropped starts", "releases", "clamps", "overflows", "index.html"):
        assert word in stdout, word
    assert "crowd" in stderr and "100%" in stderr


def test_demo_compares_the_constraint_stage(report):
    """Synchronized + support lock against naive + contact lock, each raw, in metrics and summary."""
    out, stdout, _ = report
    m = json.loads((out / "metrics.json").read_text())["constraints"]
    for lock, raw in (("synchronized + support lock", "synchronized raw"), ("naive + contact lock", "naive raw")):
        for key in ("ratio_y0", "ratio_window"):
            assert 0.0 <= m[lock][key] <= m[raw][key] <= 1.0, (lock, key)
        assert 0 <= m[lock]["pops"] <= m[lock]["releases"] and m[lock]["locked_foot_frames"] > 0
        assert m[lock]["release_gap_mean_m"] >= 0.0 and m[lock]["release_gap_p95_m"] >= 0.0
        assert f"{lock:<28} {m[lock]['ratio_y0']:.4f} | {m[lock]['ratio_window']:.4f}" in stdout
        assert f"{raw:<28} {m[raw]['ratio_y0']:.4f}" in stdout


def test_demo_timeline_replays_the_crowd(report):
    """The timeline plot replays one character's commands through synchronize: same weights."""
    m = json.loads((report[0] / "metrics.json").read_text())
    assert m["timeline"]["commands"] > 0 and m["timeline"]["steps"] > 2
    assert m["timeline"]["max_weight_difference_vs_crowd"] < 1e-5


def test_demo_says_how_its_pictures_were_chosen(report):
    """No picture is an unlabelled best case: each names its character and the rule."""
    out, stdout, stderr = report
    m = json.loads((out / "metrics.json").read_text())
    assert "median" in m["feet_character_rule"] and "not a best case" in m["feet_character_rule"]
    assert len(set(m["preview_characters"])) == 2        # --preview 2: two distinct quantiles
    shows = m["timeline"]["shows"]
    assert m["timeline"]["chosen_because"].startswith("chosen among")
    assert shows["replayed_characters"] >= 1
    if not shows["hold"]:
        assert "no element was held" in m["timeline"]["chosen_because"]
    page = (out / "index.html").read_text()
    assert "quantiles of the skating gain" in page and m["timeline"]["chosen_because"] in page
    # Progress while compiling, with what to expect (the compiled CPU frame is built once
    # per machine; the XLA engine compiles, from the cache after the first run).
    if m["engine"] == "the compiled CPU frame":
        assert "preparing the crowd step" in stderr and "built once per machine, about" in stderr
    else:
        assert "compiling the crowd step" in stderr and "first run: about" in stderr
    assert m["engine"] in ("the compiled CPU frame", "the XLA engine")


class _Images(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.src = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.src.append(dict(attrs).get("src"))


def test_index_html_references_existing_images(report):
    out = report[0]
    page = (out / "index.html").read_text()
    p = _Images()
    p.feed(page)
    assert len(p.src) >= 6
    for src in p.src:
        assert src and not src.startswith(("/", "file:", "http")), src   # relative paths
        assert (out / src).is_file(), src
    assert "<table>" in page and "foot-skating ratio" in page


def test_phases_prints_a_shared_clip(mocap_dir, tmp_path_factory, tmp_path):
    walk = mocap_dir / "cmu_mb2" / "02_01.bvh"
    png = tmp_path / "phases.png"
    r = _run(["phases", str(walk), "--cycle", "--plot", str(png)], _env(tmp_path_factory))
    assert r.returncode == 0, r.stderr
    assert "cyclic, 4 phases" in r.stdout
    for ph in ("RS", "LS", "DS"):
        assert ph in r.stdout
    assert png.is_file() and png.stat().st_size > 1000
    # A whole take, non-cyclic, and an ASF/AMC pair whose skeleton is found beside it.
    r = _run(["phases", str(mocap_dir / "cmu_mb2" / "09_01.bvh"),
              str(mocap_dir / "cmu_asfamc" / "11_01.amc")], _env(tmp_path_factory))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("non-cyclic") == 2 and "FL" in r.stdout


def test_phases_reads_a_folder_and_names_feet_with_an_option(mocap_dir, tmp_path, tmp_path_factory):
    """``phases DIR`` reads every motion file in it; ``--feet`` names unknown leg joints."""
    import re

    text = (mocap_dir / "cmu_mb2" / "02_01.bvh").read_text()
    for side, s in (("Left", "L"), ("Right", "R")):
        for a, b in (("UpLeg", "Thigh"), ("Leg", "Shin"), ("Foot", "Paw"), ("ToeBase", "Claw")):
            text = re.sub(rf"\b{side}{a}\b", f"{b}{s}", text)
    folder = tmp_path / "takes"
    folder.mkdir()
    (folder / "odd.bvh").write_text(text)
    (folder / "notes.txt").write_text("not a motion")
    env = _env(tmp_path_factory)
    r = _run(["phases", str(folder)], env)
    assert r.returncode == _cli.EXIT_ERROR
    assert r.stderr.count("\n") == 1 and "--feet left_hip=JOINT" in r.stderr
    assert "override=" not in r.stderr
    feet = [f"{side}_{role}={name}{s}" for side, s in (("left", "L"), ("right", "R"))
            for role, name in (("hip", "Thigh"), ("knee", "Shin"), ("ankle", "Paw"), ("toe", "Claw"))]
    r = _run(["phases", str(folder), "--cycle", "--feet", *feet], env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("odd: cyclic, 4 phases") and "warning" not in r.stderr
    r = _run(["phases", str(folder), str(mocap_dir / "cmu_mb2" / "09_01.bvh"), "--feet", "left_hip=Nope"], env)
    assert r.returncode == _cli.EXIT_ERROR and "--feet 'left_hip': unknown joint 'Nope'" in r.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _cli.main(["phases", str(empty)]) == _cli.EXIT_ERROR


def test_cycle_warns_on_a_take_that_is_not_a_gait(mocap_dir, tmp_path_factory):
    r = _run(["phases", str(mocap_dir / "cmu_mb2" / "02_04.bvh"), "--cycle"], _env(tmp_path_factory))
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "warning" in line]
    assert len(warned) == 1 and "not a gait cycle" in warned[0] and "RS DS" in warned[0]


def test_help_usage_and_argument_errors_answer_before_jax(tmp_path):
    """``crowdsync --help``, usage errors and an existing output file never import JAX."""
    existing = tmp_path / "report.html"
    existing.write_text("mine")
    cases = [(["--help"], 0, "COMMAND"), ([], _cli.EXIT_USAGE, "usage"),
             (["demo", "--help"], 0, "--characters"), (["demo", "--bogus"], _cli.EXIT_USAGE, "--bogus"),
             (["demo", "--out", str(existing)], _cli.EXIT_ERROR, "exists and is not a folder"),
             (["phases", str(tmp_path / "gone.bvh")], _cli.EXIT_ERROR, "gone.bvh: no such file"),
             (["bench", "--json", str(tmp_path)], _cli.EXIT_ERROR, "is a folder"),
             (["export", "--help"], 0, "--characters"),
             (["export", "--out", str(existing)], _cli.EXIT_ERROR, "exists and is not a folder"),
             (["export", "--crowd", "5", "--characters", "0", "5"], _cli.EXIT_ERROR,
              "--characters: expected indices in [0, 5) (--crowd 5), got 5")]
    for module in ("crowdsync._cli.main", "crowdsync"):
        for argv, code, expect in cases:
            r = subprocess.run([sys.executable, "-X", "importtime", "-m", module, *argv],
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == code, (argv, r.stderr[-500:])
            imported = [line.split("|")[-1].strip() for line in r.stderr.splitlines()
                        if line.startswith("import time:")]
            assert "crowdsync" in imported and "argparse" in imported, argv
            assert not [m for m in imported if m == "jax" or m.startswith("jax.")], argv
            said = r.stdout + "\n".join(line for line in r.stderr.splitlines()
                                         if not line.startswith("import time:"))
            assert expect in said, (argv, said)
    assert existing.read_text() == "mine"


def test_bench_tiny(tmp_path_factory, tmp_path):
    js, png = tmp_path / "bench.json", tmp_path / "bench.png"
    r = _run(["bench", "--sizes", "50", "--frames", "20", "--repeats", "2", "--json", str(js),
              "--plot", str(png), "--quiet"], _env(tmp_path_factory))
    assert r.returncode == 0, r.stderr
    res = json.loads(js.read_text())
    assert {x["method"] for x in res} == {"step", "run (lax.scan)"}
    for x in res:
        assert x["N"] == 50 and x["frames"] == 20
        assert math.isfinite(x["median_ms"]) and x["median_ms"] > 0
        assert x["p10_ms"] <= x["median_ms"] <= x["p90_ms"]
    assert "ms/frame" in r.stdout and "machine" in r.stdout
    assert png.is_file() and png.stat().st_size > 1000


@pytest.mark.parametrize("argv, expect", [
    (["demo", "--characters", "0"], "--characters"),
    (["demo", "--seconds", "-1"], "--seconds"),
    (["demo", "--seconds", "abc"], "--seconds"),
    (["demo", "--preview", "x"], "--preview"),
    (["demo", "--bogus"], "--bogus"),
    (["bench", "--sizes", "0"], "--sizes"),
    (["bench", "--methods", "fast"], "--methods"),
    (["export", "--format", "fbx"], "--format"),
    (["export", "--characters", "-1"], "--characters"),
    (["phases"], "FILE"),
    (["nothing"], "nothing"),
])
def test_usage_errors_are_one_line(argv, expect, capsys):
    with pytest.raises(SystemExit) as e:
        _cli.main(argv)
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0, err
    assert expect in err and "--help" in err


def test_file_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [(["phases", str(tmp_path / "missing.bvh")], "missing.bvh"),
             (["phases", str(bad)], "bad.bvh"),
             (["phases", str(tmp_path / "x.txt")], ".txt"),
             (["phases", str(tmp_path / "01_01.amc")], "01_01.amc"),
             (["demo", "--clips", str(tmp_path / "nowhere")], "--clips"),
             (["demo", "--clips", str(empty)], "no .bvh files")]
    (tmp_path / "x.txt").write_text("x")
    (tmp_path / "01_01.amc").write_text(":FULLY-SPECIFIED\n1\nroot 0 0 0 0 0 0\n")
    for argv, expect in cases:
        code = _cli.main(argv)
        err = capsys.readouterr().err
        assert code == _cli.EXIT_ERROR, argv
        assert err.strip().count("\n") == 0, err
        assert expect in err and "Traceback" not in err, err
        assert err.startswith(f"crowdsync {argv[0]}: error: ")


def test_malformed_file_in_a_subprocess_has_no_traceback(tmp_path, tmp_path_factory):
    bad = tmp_path / "truncated.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
                   "Zrotation Yrotation Xrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0 0 0 0\n")
    r = _run(["phases", str(bad)], _env(tmp_path_factory), timeout=300)
    assert r.returncode == _cli.EXIT_ERROR
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "truncated.bvh" in r.stderr


@pytest.mark.parametrize("command", ["demo", "phases", "bench", "export"])
def test_help_explains_every_option(command, capsys):
    parser = _cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    for action in sub._actions:
        assert action.help, (command, action.dest)
    with pytest.raises(SystemExit) as e:
        _cli.main([command, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for action in sub._actions:
        for opt in action.option_strings:
            assert opt in text, (command, opt)
    assert "default" in text or command == "phases"


def test_top_level_help_lists_commands(capsys):
    with pytest.raises(SystemExit):
        _cli.main(["--help"])
    text = capsys.readouterr().out
    for command in ("demo", "phases", "bench", "export"):
        assert command in text
    assert _cli.main([]) == _cli.EXIT_USAGE


@pytest.mark.slow
def test_quickstart_example_runs(tmp_path_factory):
    """The README's quick start (examples/quickstart.py) runs as printed."""
    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "quickstart.py"
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       env=_env(tmp_path_factory), timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "character 0: clips" in r.stdout and "foot-skating ratio:" in r.stdout
    assert "start slot 1 run: joined" in r.stdout

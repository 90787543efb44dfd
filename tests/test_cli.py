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

import numpy as np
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
    """``crowdsync demo --crowd 50 --seconds 3`` once per session (shared by modules, and
    by pytest-xdist's workers: the first to ask makes it while the other waits).

    Seed 1 gives a sampled character whose naive crossfade blends RS with LS (as the
    default run does, where 20 of the 32 sampled characters do): the report must show it.
    """
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's folder, above each worker's own
    out = base / "demo_report"
    done = out / "stdout.txt"
    with open(base / "demo_report.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            r = _run(["demo", "--crowd", "50", "--seconds", "3", "--out", str(out), "--sample", "8",
                      "--preview", "2", "--seed", "1"], _env(tmp_path_factory))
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
    assert m["characters"] == 50 and m["frames"] == 180 and m["fps"] == 60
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


def test_demo_shows_a_naive_conflict_and_what_crowdsync_does_instead(report):
    """The report's character has naive RS + LS frames, none synchronized, and the picture shows them."""
    from PIL import Image

    out, stdout, _ = report
    m = json.loads((out / "metrics.json").read_text())
    tl = m["timeline"]
    assert tl["naive_conflict"] and tl["naive_conflict_frames"] >= 1
    assert tl["synchronized_conflict_frames"] == 0
    assert tl["sampled_characters_with_naive_conflict"] >= 1
    assert tl["window_s"][0] <= tl["moment_s"] < tl["window_s"][1]
    assert tl["delayed_start_s"] is not None or tl["slowed_frames"] > 0
    assert "plants the right foot of" in tl["shows"] and "the left of" in tl["shows"]
    assert tl["shows"] in stdout and html.escape(tl["shows"]) in (out / "index.html").read_text()
    # The ERR box is drawn (plot.PHASE_COLORS red), once: in the naive half of the figure.
    with Image.open(out / "timeline.png") as im:
        rgb = np.asarray(im.convert("RGB")).astype(int)
    red = (np.abs(rgb - (0xDE, 0x2D, 0x26)).sum(-1) < 30)
    rows = np.flatnonzero(red[:, 60:].sum(axis=1) > 20)
    assert rows.size > 5 and rows.max() < rgb.shape[0] * 0.55, rows
    # The preview's first row is that character, and its naive cell says ERR at some frame.
    assert m["preview_characters"][0] == tl["character"]


def _mechanism_case():
    """Two characters, 3 slots, 120 frames at 60 fps: character 1 blends RS (slot 0, clip 5)
    with LS (slot 1, clip 6) on frames 50-55 and slot 1's start was requested at frame 40 and
    joined at 48; slot 2 (clip 7) had a longer delay, unrelated to the conflict."""
    s, f, a = 2, 120, 3
    conflict = np.zeros((s, f), bool)
    conflict[1, 50:56] = True
    requested = np.full((s, f, a), -1)
    requested[1, 48, 1] = 40
    requested[1, 100, 2] = 70
    speed = np.ones((s, f, a))
    weights = np.ones((s, f, a))
    clip_ids = np.broadcast_to(np.array([5, 6, 7]), (s, f, a)).copy()
    phases = np.zeros((s, f, a), np.int8)
    phases[1, :, 0], phases[1, :, 1] = 1, 2            # RS in slot 0, LS in slot 1
    return conflict, requested, speed, weights, phases, clip_ids


def test_find_mechanism_picks_the_conflict_and_the_delay_of_its_clips():
    from crowdsync._cli.demo.mechanism import find_mechanism

    conflict, requested, speed, weights, phases, clip_ids = _mechanism_case()
    m = find_mechanism(conflict, requested, speed, weights, phases, clip_ids, 60.0, window_s=1.0)
    assert (m.index, m.frame, m.conflict, m.conflict_frames) == (1, 50, True, 6)
    assert m.right == (0, 5) and m.left == (1, 6)
    assert m.delay == (1, 40, 48)                      # not slot 2's longer, unrelated delay
    assert m.window == (20, 80) and m.characters_with_conflict == 1 and m.slowed_frames == 0
    # A clip slowed next to the conflict counts as its resolution too.
    requested[1, 48, 1] = -1
    speed[1, 45:60, 1] = 0.5
    m = find_mechanism(conflict, requested, speed, weights, phases, clip_ids, 60.0, window_s=1.0)
    assert m.delay is None and m.slowed_frames == 15
    # No conflict anywhere: the longest delayed start, said to be no conflict.
    m = find_mechanism(np.zeros_like(conflict), requested, speed, weights, phases, clip_ids, 60.0)
    assert not m.conflict and m.delay == (2, 70, 100) and m.right is None


def test_demo_says_how_its_pictures_were_chosen(report):
    """No picture is an unlabelled best case: each names its character and the rule."""
    out, stdout, stderr = report
    m = json.loads((out / "metrics.json").read_text())
    assert "median" in m["feet_character_rule"] and "not a best case" in m["feet_character_rule"]
    assert len(set(m["preview_characters"])) == 2        # --preview 2: two distinct characters
    page = (out / "index.html").read_text()
    assert "quantiles of the skating gain" in page and "is picked first for a delayed start" in page
    # Every figure names the datum its contact heights are measured from.
    assert page.count("above y = 0") >= 4 and "the built-in clips" in page
    # Progress while compiling, with what to expect (the compiled CPU frame came with the
    # package, or is built once per machine; the XLA engine compiles, from the cache after
    # the first run).
    if m["engine"] == "the compiled CPU frame":
        from crowdsync._engine import fast

        where = "installed with the package" if fast.packaged_path().exists() else "built once per machine, about"
        assert "preparing the crowd step" in stderr and where in stderr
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
    """``crowdsync --help``, ``--version``, usage errors, an existing output file and a file of the
    wrong type never import JAX; ``crowdsync samples`` copies the samples without it."""
    import crowdsync

    existing = tmp_path / "report.html"
    existing.write_text("mine")
    motion, tracks = tmp_path / "walk.bvh", tmp_path / "tracks.csv"
    motion.write_text("not read: the extension is checked first")
    tracks.write_text("agent,time,x,y\n")
    wrong = tmp_path / "walk.txt"
    wrong.write_text("x")
    cases = [(["--help"], 0, "COMMAND"), ([], _cli.EXIT_USAGE, "usage"),
             (["--version"], 0, f"crowdsync {crowdsync.__version__}"),
             (["demo", "--help"], 0, "--crowd"), (["demo", "--bogus"], _cli.EXIT_USAGE, "--bogus"),
             (["demo", "--crowd", "0"], _cli.EXIT_USAGE, "--crowd: must be at least 1, got 0"),
             (["demo", "--characters", "5"], _cli.EXIT_USAGE, "--characters"),
             (["phases", str(wrong)], _cli.EXIT_ERROR,
              f"FILE: {str(wrong)!r} has '.txt'; expected a motion file (.bvh or .amc)"),
             (["phases", str(motion), "--asf", str(wrong)], _cli.EXIT_ERROR, "--asf: "),
             (["phases", str(motion), "--plot", str(tmp_path / "feet.jpg")], _cli.EXIT_ERROR,
              "--plot: "),
             (["bench", "--json", str(tmp_path / "bench.txt")], _cli.EXIT_ERROR,
              "--json: " + repr(str(tmp_path / "bench.txt")) + " has '.txt'; expected a JSON file (.json)"),
             (["bench", "--plot", str(tmp_path / "bench")], _cli.EXIT_ERROR, "has no extension"),
             (["animate-tracks", str(motion)], _cli.EXIT_ERROR,
              f"TRACKS: {str(motion)!r} has '.bvh'; expected a tracks file"),
             (["animate-tracks", str(tracks), "--out", str(existing)], _cli.EXIT_ERROR,
              "exists and is not a folder"),
             (["samples", "--out", str(existing)], _cli.EXIT_ERROR, "exists and is not a folder"),
             (["samples", "--out", str(tmp_path / "samples")], 0, "walk.bvh"),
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
    copied = sorted(p.name for p in (tmp_path / "samples").iterdir())
    assert copied == ["SAMPLES.md", "tracks.csv", "walk.bvh"], copied


def test_version_is_the_package_version(capsys):
    import crowdsync

    with pytest.raises(SystemExit) as e:
        _cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"crowdsync {crowdsync.__version__}"


def test_one_meaning_per_option_name():
    """An option name means the same in every command (``--crowd N`` a count, ``--characters I ...``
    indices): same number of values, same type, same metavar."""
    parser = _cli.build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    seen = {}
    for command, sub in commands.items():
        for action in sub._actions:
            for opt in action.option_strings:
                if opt in ("-h", "--help"):
                    continue
                kind = (action.nargs, getattr(action.type, "__name__", action.type), action.metavar,
                        type(action).__name__)
                seen.setdefault(opt, {}).setdefault(kind, []).append(command)
    differ = {opt: kinds for opt, kinds in seen.items() if len(kinds) > 1}
    assert not differ, differ
    assert set(seen["--crowd"][next(iter(seen["--crowd"]))]) == {"demo", "export"}
    assert next(iter(seen["--characters"]))[0] == "+"


def test_samples_copies_and_keeps_existing_files(tmp_path, capsys):
    import crowdsync.samples as samples

    out = tmp_path / "here"
    assert _cli.main(["samples", "--out", str(out)]) == 0
    for name, file in samples.FILES.items():
        assert (out / file).read_bytes() == samples.path(name).read_bytes()
    (out / "walk.bvh").write_text("mine")
    assert _cli.main(["samples", "--out", str(out)]) == 0
    assert "exists, kept" in capsys.readouterr().out and (out / "walk.bvh").read_text() == "mine"
    assert _cli.main(["samples", "--out", str(out), "--force"]) == 0
    assert (out / "walk.bvh").read_bytes() == samples.path("walk").read_bytes()
    with pytest.raises(ValueError, match=r"name: unknown sample 'run' \(known: tracks, walk\)"):
        samples.path("run")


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
    (["demo", "--crowd", "0"], "--crowd"),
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


@pytest.mark.parametrize("command", ["demo", "phases", "bench", "export", "animate-tracks", "samples"])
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
    for command in ("demo", "phases", "bench", "export", "animate-tracks", "samples", "--version"):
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


def test_rate_stats_counts_the_weighted_slots_of_blended_frames():
    """dτ/dt of the weighted slots of frames where two or more slots have weight: one
    character, 4 frames, 2 slots, rates chosen by hand."""
    import types

    from crowdsync._cli.demo.report import rate_stats

    w = np.array([[[1.0, 0.0], [0.5, 0.5], [0.2, 0.8], [0.0, 1.0]]])
    r = np.array([[[9.0, 0.0], [1.0, 3.0], [0.5, 1.2], [0.1, 1.0]]])
    got = rate_stats(types.SimpleNamespace(weights=w, speed=r))
    # frames 1 and 2 blend: rates 1.0, 3.0, 0.5, 1.2 -> 2 of 4 in [0.67, 1.5]
    assert got["slot_frames"] == 4 and got["in_range_share"] == 0.5
    assert got["min"] == 0.5 and got["max"] == 3.0 and got["range"] == [0.67, 1.5]
    assert rate_stats(types.SimpleNamespace(weights=w[:, :1], speed=r[:, :1]))["in_range_share"] is None


def test_demo_warp_caption_says_what_the_figure_shows(report):
    """The warp figure's caption names its slot and clips and the dτ/dt range it plots, and
    the crowd-wide rate figures, all from metrics.json."""
    out, _, _ = report
    m = json.loads((out / "metrics.json").read_text())
    tl, rates = m["timeline"], m["rates"]
    page = (out / "index.html").read_text()
    assert f"slot {tl['warp_slot']} (" in page and all(html.escape(c) in page for c in tl["warp_clips"])
    assert f"from {tl['warp_rate_min']:.2f} to {tl['warp_rate_max']:.2f}" in page
    assert 0.0 < tl["warp_rate_min"] <= tl["warp_rate_max"]
    assert rates["slot_frames"] > 0 and 0.0 <= rates["in_range_share"] <= 1.0
    assert f"{100 * rates['in_range_share']:.1f} %" in page
    assert "held) until the feet agree" not in page

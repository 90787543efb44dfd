"""The ``crowdsync`` command line's parser, and the checks of its arguments that need no JAX.

``import crowdsync`` loads no JAX (its names load on first use), so the command parses its
arguments, answers ``--help`` and usage errors and runs :data:`EARLY_CHECKS` (an output
that is a file, a missing input, a file of the wrong type) before JAX is imported. The
commands themselves are in ``main.py``.
"""

from __future__ import annotations

import argparse
import pathlib

EXIT_ERROR = 1
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def _positive_int(text: str) -> int:
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _nonnegative_int(text: str) -> int:
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _version() -> str:
    from .._version import __version__

    return f"crowdsync {__version__}"


def build_parser() -> argparse.ArgumentParser:
    """The ``crowdsync`` argument parser (``demo``, ``phases``, ``bench``, ``export``,
    ``animate-tracks``, ``samples``).

    One option name means one thing in every command: ``--crowd N`` is the number of
    characters in a crowd (``demo``, ``export``), ``--characters I ...`` a list of character
    indices (``export``).
    """
    p = _Parser(prog="crowdsync",
                description="Support-phase synchronization of blended motions for crowds "
                            "(Ménardais et al., SCA 2004), on JAX.",
                epilog="Run 'crowdsync COMMAND --help' for the options of each command.")
    p.add_argument("--version", action="version", version=_version(),
                   help="print the version (crowdsync X.Y.Z) and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    d = sub.add_parser(
        "demo", help="animate a random crowd, synchronized and not, and write a report",
        description="Animate a crowd whose characters switch between walking, running, standing, "
                    "jumping and punching at random (one start or stop every 1-3 s each), advance "
                    "it frame by frame with the crowd engine, and compare its foot skating with a "
                    "naive crossfade of the same clips with the same weights. Prints a summary and "
                    "writes a report folder: index.html, metrics.json, PNG plots and preview.gif.")
    d.add_argument("--crowd", type=_positive_int, default=1000, metavar="N",
                   help="characters in the crowd (default 1000)")
    d.add_argument("--seconds", type=_positive_float, default=10.0, metavar="S",
                   help="simulated seconds (default 10)")
    d.add_argument("--fps", type=_positive_float, default=60.0,
                   help="frames per second (default 60)")
    d.add_argument("--clips", type=pathlib.Path, default=None, metavar="DIR",
                   help="a folder of BVH files to use instead of the built-in clips: takes with a "
                        "gait cycle loop (walk, run), the others play once; the built-in stand is "
                        "the neutral pose (default: the built-in clips)")
    d.add_argument("--out", type=pathlib.Path, default=pathlib.Path("crowdsync-report"), metavar="DIR",
                   help="report folder, created if needed (default ./crowdsync-report)")
    d.add_argument("--seed", type=_int, default=0, help="random seed of the traffic (default 0)")
    d.add_argument("--sample", type=_positive_int, default=32, metavar="K",
                   help="characters posed and measured for foot skating (default 32)")
    d.add_argument("--preview", type=_nonnegative_int, default=3, metavar="K",
                   help="characters side by side in preview.gif; 0 writes no GIF (default 3)")
    d.add_argument("--quiet", action="store_true", help="no progress bar on stderr")

    ph = sub.add_parser(
        "phases", help="detect and print the support phases of motion files",
        description="Read motion files (BVH, or ASF/AMC), detect their foot contacts and print "
                    "their support-phase sequences (DS double support, RS/LS right/left foot, "
                    "FL flight) with start, end and duration of every phase.")
    ph.add_argument("files", nargs="+", type=pathlib.Path, metavar="FILE",
                    help=".bvh or .amc files, or folders (every .bvh and .amc file in a folder, "
                         "by name); an .amc needs its skeleton: --asf, or SUBJECT.asf beside it "
                         "for SUBJECT_TRIAL.amc")
    ph.add_argument("--cyclic", action="store_true",
                    help="the files are loops: detect them as cyclic clips (runs across the wrap merged)")
    ph.add_argument("--cycle", action="store_true",
                    help="cut one clean gait cycle out of each take first, then detect it as cyclic "
                         "(warns when the cycle found is not a walk or run: both feet in turn, "
                         "the root moving)")
    ph.add_argument("--feet", nargs="+", default=None, metavar="ROLE=JOINT",
                    help="name the leg joints of a skeleton whose feet are not recognized, e.g. "
                         "--feet left_hip=lThigh left_knee=lShin left_ankle=lFoot right_hip=rThigh "
                         "right_knee=rShin right_ankle=rFoot (roles: left_/right_ hip, knee, "
                         "ankle, toe; a JOINT is a name or an index, -1 for no toe)")
    ph.add_argument("--plot", type=pathlib.Path, default=None, metavar="OUT.png",
                    help="also plot the feet's heights with the phases as bands into this PNG")
    ph.add_argument("--asf", type=pathlib.Path, default=None, metavar="FILE",
                    help="the ASF skeleton of .amc files")
    ph.add_argument("--height", type=_positive_float, default=None,
                    help="contact height threshold in leg lengths above the floor (default 0.2)")
    ph.add_argument("--speed", type=_positive_float, default=None,
                    help="contact speed threshold in leg lengths per second (default 1.3)")
    ph.add_argument("--min-duration", type=_positive_float, default=0.04, metavar="S",
                    help="shortest phase kept, in seconds (default 0.04)")

    b = sub.add_parser(
        "bench", help="measure the crowd step cost per frame for growing crowds",
        description="Time the crowd engine on random command traffic for each crowd size: "
                    "'step' is one jitted call and a host sync per frame (a game loop), 'run' is "
                    "all frames in one lax.scan. Compile time is reported apart; ms per frame are "
                    "medians over the repeats.")
    b.add_argument("--sizes", type=_positive_int, nargs="+", default=[1000, 10000], metavar="N",
                   help="crowd sizes (default 1000 10000)")
    b.add_argument("--frames", type=_positive_int, default=240, metavar="F",
                   help="frames per repeat, at least 2 (default 240)")
    b.add_argument("--repeats", type=_positive_int, default=3, help="timed repeats (default 3)")
    b.add_argument("--methods", nargs="+", choices=("step", "run"), default=["step", "run"],
                   help="what to time (default both)")
    b.add_argument("--seed", type=_int, default=0, help="random seed of the traffic (default 0)")
    b.add_argument("--json", type=pathlib.Path, default=None, metavar="FILE",
                   help="write the results as a JSON list of {method, N, median_ms, ...}")
    b.add_argument("--plot", type=pathlib.Path, default=None, metavar="OUT.png",
                   help="plot ms per frame against N with the 16.7 ms line into this PNG")
    b.add_argument("--quiet", action="store_true", help="no progress bar on stderr")

    x = sub.add_parser(
        "export", help="write characters of the demo's crowd as BVH and glTF animation files",
        description="Run the demo's crowd (the same random traffic and sizes as 'crowdsync demo' "
                    "with the same --crowd, --fps and --seed), pose the chosen characters with "
                    "bones at their rest lengths, and write them in metres, y up, facing +z: "
                    "character_I.bvh each (centimetres in the file) and crowd.glb (glTF 2.0, one "
                    "skinned and animated skeleton per character; needs pygltflib), and with --format usd "
                    "crowd.usd (UsdSkel: one shared skeleton, an animation per character; needs "
                    "usd-core). The planted feet are "
                    "held by the support constraints unless --raw.")
    x.add_argument("--characters", type=_nonnegative_int, nargs="+", default=[0, 1, 2], metavar="I",
                   help="indices of the characters to write, in [0, --crowd) (default 0 1 2)")
    x.add_argument("--format", nargs="+", choices=("bvh", "gltf", "usd", "glb"), default=["bvh", "gltf"],
                   help="file formats (default bvh and gltf; glb writes character_I.glb each; usd writes crowd.usd, UsdSkel with one shared "
                        "skeleton, and needs usd-core: pip install \"crowdsync[usd]\")")
    x.add_argument("--out", type=pathlib.Path, default=pathlib.Path("crowdsync-export"), metavar="DIR",
                   help="output folder, created if needed (default ./crowdsync-export)")
    x.add_argument("--crowd", type=_positive_int, default=1000, metavar="N",
                   help="characters in the crowd (default 1000, as the demo)")
    x.add_argument("--seconds", type=_positive_float, default=10.0, metavar="S",
                   help="simulated seconds (default 10)")
    x.add_argument("--fps", type=_positive_float, default=60.0, help="frames per second (default 60)")
    x.add_argument("--seed", type=_int, default=0, help="random seed of the traffic (default 0)")
    x.add_argument("--raw", action="store_true",
                   help="write the synchronized blend without the support constraints (planted feet)")
    x.add_argument("--quiet", action="store_true", help="no progress on stderr")

    from . import tracks as _cli_tracks
    _cli_tracks.add_parser(sub, _positive_float)

    s = sub.add_parser(
        "samples", help="copy the sample capture and tracks file that ship with crowdsync into a folder",
        description="Copy the samples that ship with crowdsync into a folder: walk.bvh (a real CMU "
                    "walk, 02_01; see SAMPLES.md for its credit) and tracks.csv (a few agents' "
                    "tracks, agent,time,x,y,heading), so that 'crowdsync phases walk.bvh' and "
                    "'crowdsync animate-tracks tracks.csv' run as written. Existing files of the same "
                    "names are left alone unless --force.")
    s.add_argument("--out", type=pathlib.Path, default=pathlib.Path("."), metavar="DIR",
                   help="folder to copy them into, created if needed (default: the current folder)")
    s.add_argument("--force", action="store_true", help="overwrite files that already exist")
    return p


# --- checks that need no JAX ----------------------------------------------------------

MOTION_SUFFIXES = (".bvh", ".amc")
"""Motion files ``phases`` reads (a folder: every such file in it)."""
TRACKS_SUFFIXES = (".csv", ".tsv", ".txt", ".traj", ".dat", ".parquet", ".pq", ".sqlite", ".sqlite3", ".db")
"""Tracks files ``animate-tracks`` reads: text tables (CSV, TSV, Vadere's ``.traj``, ...), Parquet, or a
JuPedSim SQLite trajectory file."""
PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""File types a ``--plot`` output may have (what matplotlib writes by the name's extension)."""


def _suffix_problem(option: str, path: pathlib.Path | None, suffixes: tuple[str, ...],
                    what: str) -> str | None:
    """Why ``path`` (given to ``option``) has the wrong extension for ``what``, or None."""
    if path is None or path.suffix.lower() in suffixes:
        return None
    got = repr(path.suffix) if path.suffix else "no extension"
    return f"{option}: {str(path)!r} has {got}; expected {what} ({' or '.join(suffixes)})"


def _output_file_problem(option: str, path: pathlib.Path | None, suffixes: tuple[str, ...],
                         what: str) -> str | None:
    if path is not None and path.is_dir():
        return f"{option}: {str(path)!r} is a folder; give a file name"
    return _suffix_problem(option, path, suffixes, what)


def _output_folder_problem(path: pathlib.Path, what: str = "a folder") -> str | None:
    if path.exists() and not path.is_dir():
        return f"--out: {str(path)!r} exists and is not a folder; give {what} (created if needed)"
    return None


def _check_demo(args) -> str | None:
    problem = _output_folder_problem(args.out, "a folder for the report")
    if problem:
        return problem
    if args.clips is not None and not args.clips.is_dir():
        return f"--clips: {str(args.clips)!r} is not a folder"
    return None


def _check_phases(args) -> str | None:
    for path in args.files:
        if not path.exists():
            return f"{path}: no such file"
        if path.is_file():
            problem = _suffix_problem("FILE", path, MOTION_SUFFIXES, "a motion file")
            if problem:
                return problem
    if args.asf is not None:
        if not args.asf.is_file():
            return f"--asf: {str(args.asf)!r}: no such file"
        problem = _suffix_problem("--asf", args.asf, (".asf",), "an ASF skeleton")
        if problem:
            return problem
    return _output_file_problem("--plot", args.plot, PLOT_SUFFIXES, "a picture")


def _check_bench(args) -> str | None:
    return (_output_file_problem("--json", args.json, (".json",), "a JSON file")
            or _output_file_problem("--plot", args.plot, PLOT_SUFFIXES, "a picture"))


def _check_export(args) -> str | None:
    problem = _output_folder_problem(args.out)
    if problem:
        return problem
    bad = [c for c in args.characters if c >= args.crowd]
    if bad:
        return f"--characters: expected indices in [0, {args.crowd}) (--crowd {args.crowd}), got {bad[0]}"
    return None


def _check_animate_tracks(args) -> str | None:
    if not args.tracks.is_file():
        return f"{args.tracks}: no such file"
    problem = (_suffix_problem("TRACKS", args.tracks, TRACKS_SUFFIXES, "a tracks file")
               or _output_folder_problem(args.out))
    if problem:
        return problem
    if args.tracks.suffix.lower() in (".parquet", ".pq"):
        import importlib.util

        if importlib.util.find_spec("pyarrow") is None:
            return (f'{args.tracks}: reading Parquet needs pyarrow: pip install "crowdsync[parquet]" '
                    "(or pip install pyarrow); it is not read as text")
    if args.format is not None and "none" in args.format and len(args.format) > 1:
        return f"--format: 'none' cannot be combined with other formats, got {' '.join(args.format)}"
    return None


def _check_samples(args) -> str | None:
    return _output_folder_problem(args.out)


EARLY_CHECKS = {"demo": _check_demo, "phases": _check_phases, "bench": _check_bench,
                "export": _check_export, "animate-tracks": _check_animate_tracks,
                "samples": _check_samples}
"""Checks of the arguments that need no JAX: run before the command starts (one line, exit 1)."""

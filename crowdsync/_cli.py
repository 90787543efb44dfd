"""The ``crowdsync`` command line: ``demo``, ``phases`` and ``bench``.

Every error a user can cause (a bad option, a missing or malformed file) is reported as
one line on stderr with a non-zero exit status, never a traceback. Compiled kernels are
kept in ``~/.cache/crowdsync/jax`` between runs (:func:`enable_compilation_cache`)::

    crowdsync demo                       # 1000 characters, report in ./crowdsync-report
    crowdsync phases walk.bvh --cycle    # support phases of a clip
    crowdsync bench --sizes 1000 10000   # crowd step cost per frame
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

EXIT_ERROR = 1
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _nonnegative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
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


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    """The ``crowdsync`` argument parser (``demo``, ``phases``, ``bench``)."""
    p = _Parser(prog="crowdsync",
                description="Support-phase synchronization of blended motions for crowds "
                            "(Ménardais et al., SCA 2004), on JAX.",
                epilog="Run 'crowdsync COMMAND --help' for the options of each command.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    d = sub.add_parser(
        "demo", help="animate a random crowd, synchronized and not, and write a report",
        description="Animate a crowd whose characters switch between walking, running, standing, "
                    "jumping and punching at random (one start or stop every 1-3 s each), advance "
                    "it frame by frame with the crowd engine, and compare its foot skating with a "
                    "naive crossfade of the same clips with the same weights. Prints a summary and "
                    "writes a report folder: index.html, metrics.json, PNG plots and preview.gif.")
    d.add_argument("--characters", type=_positive_int, default=1000, metavar="N",
                   help="number of characters (default 1000)")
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
                    help=".bvh or .amc files (an .amc needs its skeleton: --asf, or SUBJECT.asf "
                         "beside it for SUBJECT_TRIAL.amc)")
    ph.add_argument("--cyclic", action="store_true",
                    help="the files are loops: detect them as cyclic clips (runs across the wrap merged)")
    ph.add_argument("--cycle", action="store_true",
                    help="cut one clean gait cycle out of each take first, then detect it as cyclic")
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

    from . import _cli_tracks
    _cli_tracks.add_parser(sub, _positive_float)
    return p


# --- commands -----------------------------------------------------------------------------

def _cmd_demo(args) -> int:
    from . import _demo

    res = _demo.run_demo(characters=args.characters, seconds=args.seconds, fps=args.fps,
                         seed=args.seed, clips_dir=args.clips, out=args.out, sample=args.sample,
                         preview=args.preview, progress=not args.quiet)
    print(_demo.summary(res.metrics))
    print(f"  report          {res.out / 'index.html'}")
    return 0


def _read_motion(path: pathlib.Path, asf: pathlib.Path | None):
    import crowdsync as cs

    if not path.exists():
        raise OSError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return cs.read_bvh(path)
    if suffix == ".amc":
        skel = asf
        if skel is None:
            subject = path.stem.split("_")[0]
            skel = path.with_name(subject + ".asf")
            if not skel.exists():
                raise ValueError(f"{path}: an .amc file needs its skeleton; pass --asf FILE "
                                 f"(looked for {skel})")
        return cs.read_asf_amc(skel, path)
    raise ValueError(f"{path}: unknown motion file type {path.suffix!r} (expected .bvh or .amc)")


def _cmd_phases(args) -> int:
    import crowdsync as cs

    done = []
    for path in args.files:
        motion = _read_motion(path, args.asf)
        if args.cycle:
            motion = cs.extract_cycle(motion, height=args.height, speed=args.speed,
                                      min_duration=args.min_duration)
        cyclic = bool(args.cyclic or args.cycle)
        clip = cs.detect_phases(motion, cyclic=cyclic, height=args.height, speed=args.speed,
                                min_duration=args.min_duration, name=path.stem)
        print(cs.format_phases(clip))
        done.append((motion, clip))
    if args.plot is not None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(done), 1, figsize=(10, 2.8 * len(done)), squeeze=False,
                                 constrained_layout=True)
        for ax, (motion, clip) in zip(axes[:, 0], done):
            cs.plot_phases(motion, clip, ax=ax)
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=90)
        plt.close(fig)
        print(f"plot: {args.plot}")
    return 0


def _cmd_bench(args) -> int:
    from . import _demo

    results = _demo.run_bench(args.sizes, frames=max(args.frames, 2), repeats=args.repeats,
                              seed=args.seed, methods=tuple(args.methods), progress=not args.quiet)
    print(_demo.bench_table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"json: {args.json}")
    if args.plot is not None:
        import matplotlib.pyplot as plt

        from .plot import plot_budget

        fig = plot_budget(results)
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=90)
        plt.close(fig)
        print(f"plot: {args.plot}")
    return 0


def _cmd_animate_tracks(args) -> int:
    from . import _cli_tracks
    return _cli_tracks.run(args)


_COMMANDS = {"demo": _cmd_demo, "phases": _cmd_phases, "bench": _cmd_bench,
             "animate-tracks": _cmd_animate_tracks}


def enable_compilation_cache() -> str | None:
    """Keeps JAX's compiled kernels between runs (the crowd step compiles in seconds).

    Uses ``$XDG_CACHE_HOME/crowdsync/jax`` (``~/.cache/crowdsync/jax``) unless
    ``JAX_COMPILATION_CACHE_DIR`` is already set (then JAX uses that) or
    ``CROWDSYNC_NO_CACHE`` is set. Returns the folder in use, or None.
    """
    if os.environ.get("CROWDSYNC_NO_CACHE"):
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
    folder = base / "crowdsync" / "jax"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    return str(folder)


def main(argv=None, *, cache: bool | None = None) -> int:
    """Runs the ``crowdsync`` command line; returns the exit status.

    Args:
      argv: the arguments (default ``sys.argv[1:]``).
      cache: keep compiled kernels between runs (:func:`enable_compilation_cache`);
        default: only when run as a program (``argv`` is None), so that calling
        ``main([...])`` from Python changes no global JAX setting.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    import matplotlib

    matplotlib.use("Agg")
    from .motion._bvh import MotionFileError

    if cache is None:
        cache = argv is None
    if cache:
        enable_compilation_cache()

    try:
        return _COMMANDS[args.command](args)
    except MotionFileError as e:
        print(f"crowdsync {args.command}: error: {e}", file=sys.stderr)
    except (ValueError, TypeError, OSError) as e:
        msg = str(e).replace("\n", " ") or type(e).__name__
        print(f"crowdsync {args.command}: error: {msg}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"crowdsync {args.command}: interrupted", file=sys.stderr)
        return 130
    return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())

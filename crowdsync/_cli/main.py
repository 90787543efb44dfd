"""The ``crowdsync`` command line: ``demo``, ``phases``, ``bench``, ``export``, ``animate-tracks``
and ``samples``.

Every error a user can cause (a bad option, a missing or malformed file) is reported as
one line on stderr with a non-zero exit status, never a traceback; help, usage errors and
the checks of the arguments (an output that is a file, a missing input, a file of the
wrong type) answer before JAX is imported (``args.py``), and so does ``--version``.
Compiled kernels are kept in ``~/.cache/crowdsync/jax`` between runs (``crowdsync._xla``;
``CROWDSYNC_NO_CACHE=1`` turns that off)::

    crowdsync demo                       # 1000 characters, report in ./crowdsync-report
    crowdsync samples                    # walk.bvh and tracks.csv into this folder
    crowdsync phases walk.bvh --cycle    # support phases of a clip
    crowdsync animate-tracks tracks.csv  # a simulator's tracks to a play table, BVH, glTF
    crowdsync bench --sizes 1000 10000   # crowd step cost per frame
    crowdsync export --characters 0 5 9  # BVH and glTF files of demo characters
"""

from __future__ import annotations

import json
import pathlib
import re
import sys

from .args import EARLY_CHECKS, EXIT_ERROR, EXIT_USAGE, MOTION_SUFFIXES, build_parser

# --- commands -----------------------------------------------------------------------------

def _cmd_demo(args) -> int:
    from . import demo as _demo

    res = _demo.run_demo(characters=args.crowd, seconds=args.seconds, fps=args.fps,
                         seed=args.seed, clips_dir=args.clips, out=args.out, sample=args.sample,
                         preview=args.preview, progress=not args.quiet)
    print(_demo.summary(res.metrics))
    print(f"  report          {res.out / 'index.html'}")
    return 0


def _motion_files(paths) -> list[pathlib.Path]:
    """The files to read: each path, or every .bvh/.amc file of a folder (sorted by name)."""
    out = []
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.iterdir()
                           if p.is_file() and p.suffix.lower() in MOTION_SUFFIXES)
            if not found:
                raise ValueError(f"{path}: a folder with no .bvh or .amc file")
            out.extend(found)
        else:
            out.append(path)
    return out


def _feet_override(items) -> dict:
    """``["left_hip=lThigh", "left_toe=-1", ...]`` as ``{role: name or index}``."""
    out = {}
    for item in items:
        role, sep, joint = item.partition("=")
        if not sep or not role or not joint:
            raise ValueError(f"--feet: expected ROLE=JOINT (e.g. left_hip=lThigh), got {item!r}")
        try:
            out[role] = int(joint)
        except ValueError:
            out[role] = joint
    return out


_OVERRIDE_HINT = "Pass override={'left_hip': name, ...} to name them."
_FEET_HINT = ("Name them with --feet left_hip=JOINT left_knee=JOINT left_ankle=JOINT "
              "right_hip=JOINT right_knee=JOINT right_ankle=JOINT.")


def _with_feet(motion, override: dict | None):
    """``motion`` with its feet found, or named by ``--feet`` (errors in the CLI's terms)."""
    import dataclasses

    from .. import motion as M

    if override is None and motion.feet is not None:
        return motion
    try:
        feet = M.find_feet(motion.joint_names, motion.parents, override=override)
    except ValueError as e:
        text = re.sub(r"override\[('[^']*')\]", r"--feet \1", str(e)).replace("override:", "--feet:")
        raise ValueError(f"{motion.source or motion.name}: "
                         + text.replace(_OVERRIDE_HINT, _FEET_HINT)) from None
    return dataclasses.replace(motion, feet=feet)


def _read_motion(path: pathlib.Path, asf: pathlib.Path | None):
    from .. import motion as M

    if not path.exists():
        raise OSError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return M.read_bvh(path)
    if suffix == ".amc":
        skel = asf
        if skel is None:
            subject = path.stem.split("_")[0]
            skel = path.with_name(subject + ".asf")
            if not skel.exists():
                raise ValueError(f"{path}: an .amc file needs its skeleton; pass --asf FILE "
                                 f"(looked for {skel})")
        return M.read_asf_amc(skel, path)
    raise ValueError(f"{path}: unknown motion file type {path.suffix!r} (expected .bvh or .amc)")


GAIT_MIN_SPEED = 0.5
"""Root speed (leg lengths per second) below which a cut cycle is not called a gait."""


def gait_warning(clip) -> str | None:
    """Why a cycle cut by ``--cycle`` is not a walk or run (None when it is one)."""
    import numpy as np

    from .._engine.algebra import Phase

    phases = {int(p) for p in clip.phases}
    problems = []
    if not {int(Phase.RS), int(Phase.LS)} <= phases:
        names = " ".join(Phase(int(p)).name for p in clip.phases)
        problems.append(f"its phases ({names}) do not alternate the feet")
    speed = float(np.linalg.norm(np.asarray(clip.poses.root_velocity).mean(axis=0))) \
        if clip.poses is not None else float("nan")
    if speed < GAIT_MIN_SPEED:
        problems.append(f"its root moves {speed:.2f} leg lengths/s (a gait moves at least "
                        f"{GAIT_MIN_SPEED})")
    if not problems:
        return None
    return (f"{clip.name}: the cycle found is probably not a gait cycle: {'; '.join(problems)}; "
            "without --cycle the whole take is detected as it is")


def _cmd_phases(args) -> int:
    from .. import motion as M

    override = _feet_override(args.feet) if args.feet else None
    done = []
    for path in _motion_files(args.files):
        motion = _with_feet(_read_motion(path, args.asf), override)
        if args.cycle:
            motion = M.extract_cycle(motion, height=args.height, speed=args.speed,
                                      min_duration=args.min_duration)
        cyclic = bool(args.cyclic or args.cycle)
        clip = M.detect_phases(motion, cyclic=cyclic, height=args.height, speed=args.speed,
                                min_duration=args.min_duration, name=path.stem)
        print(M.format_phases(clip))
        if args.cycle:
            warning = gait_warning(clip)
            if warning:
                print(f"crowdsync phases: warning: {warning}", file=sys.stderr)
        done.append((motion, clip))
    if args.plot is not None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(done), 1, figsize=(10, 2.8 * len(done)), squeeze=False,
                                 constrained_layout=True)
        for ax, (motion, clip) in zip(axes[:, 0], done):
            M.plot_phases(motion, clip, ax=ax)
        _save_plot(fig, args.plot)
    return 0


def _save_plot(fig, path) -> None:
    """Writes a figure (creating its folder), closes it and says where it went."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    print(f"plot: {path}")


def _cmd_bench(args) -> int:
    from . import demo as _demo

    results = _demo.run_bench(args.sizes, frames=max(args.frames, 2), repeats=args.repeats,
                              seed=args.seed, methods=tuple(args.methods), progress=not args.quiet)
    print(_demo.bench_table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"json: {args.json}")
    if args.plot is not None:
        from ..plot import plot_budget

        _save_plot(plot_budget(results), args.plot)
    return 0


def _cmd_export(args) -> int:
    from . import demo as _demo

    for path in _demo.export_demo_crowd(args.characters, crowd=args.crowd, seconds=args.seconds,
                                        fps=args.fps, seed=args.seed, formats=args.format, out=args.out,
                                        constraints=not args.raw, progress=not args.quiet):
        print(path)
    return 0


def _cmd_samples(args) -> int:
    from .. import samples

    for path, copied in samples.copy(args.out, force=args.force):
        print(f"{path}" + ("" if copied else "  (exists, kept; --force to overwrite)"))
    return 0


def _cmd_animate_tracks(args) -> int:
    from . import tracks as _cli_tracks
    return _cli_tracks.run(args)


_COMMANDS = {"demo": _cmd_demo, "phases": _cmd_phases, "bench": _cmd_bench,
             "animate-tracks": _cmd_animate_tracks, "export": _cmd_export, "samples": _cmd_samples}


def main(argv=None) -> int:
    """Runs the ``crowdsync`` command line; returns the exit status.

    Args:
      argv: the arguments (default ``sys.argv[1:]``).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    check = EARLY_CHECKS.get(args.command)
    message = check(args) if check is not None else None
    if message:
        print(f"crowdsync {args.command}: error: {message}", file=sys.stderr)
        return EXIT_ERROR
    if args.command == "samples":  # copies two files: no JAX, no matplotlib
        try:
            return _cmd_samples(args)
        except (ValueError, OSError) as e:
            print(f"crowdsync samples: error: {e}", file=sys.stderr)
            return EXIT_ERROR
    import matplotlib

    matplotlib.use("Agg")
    from ..motion import MotionFileError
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

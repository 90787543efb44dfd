"""Sample files that ship with crowdsync, so that every example runs from an empty folder.

Two files, found by name with :func:`path` (the one way to reach them) or copied into a
folder with :func:`copy` (what ``crowdsync samples`` does):

- ``"walk"``: ``walk.bvh``, a real motion capture, CMU take 02_02 (subject 2, "walk"),
  about 2.5 s at 120 fps, in Bruce Hahne's (cgspeed) BVH conversion, copied byte for byte.
  The data was obtained from mocap.cs.cmu.edu; the database was created with funding
  from NSF EIA-0196217. ``SAMPLES.md`` beside this file has the full credit.
- ``"tracks"``: ``tracks.csv``, six agents of a small crowd simulation for 6 s at 25 Hz
  (``agent,time,x,y,heading``: metres on the simulator's ground, z up, heading in radians
  counter-clockwise from +x), made by ``examples/make_sample_tracks.py``.

Example::

    import crowdsync as cs

    motion = cs.motion.read_bvh(cs.samples.path("walk"))
    tracks = cs.tracks.read_tracks(cs.samples.path("tracks"))

This module reads nothing and imports no JAX; it only names files.
"""

from __future__ import annotations

import pathlib
import shutil

__all__ = ["CREDIT", "FILES", "copy", "path"]

_HERE = pathlib.Path(__file__).resolve().parent

FILES = {"walk": "walk.bvh", "tracks": "tracks.csv"}
"""The samples by name: ``{name: file name}``."""
CREDIT = "SAMPLES.md"
"""The credit and licence file of the samples, copied along with them."""


def path(name: str) -> pathlib.Path:
    """The installed path of a sample file.

    Args:
      name: ``"walk"`` (a CMU walk, BVH) or ``"tracks"`` (a tracks CSV).

    Returns:
      The absolute path of the file inside the installed package (read it, do not write it).

    Raises:
      ValueError: ``name`` is not a sample (the message lists the known names).
    """
    if name not in FILES:
        raise ValueError(f"name: unknown sample {name!r} (known: {', '.join(sorted(FILES))})")
    return _HERE / FILES[name]


def copy(out: str | pathlib.Path = ".", *, force: bool = False) -> list[tuple[pathlib.Path, bool]]:
    """Copies every sample file into a folder (``walk.bvh``, ``tracks.csv``, and ``SAMPLES.md``,
    their credit).

    Args:
      out: the folder, created if needed (default the current folder).
      force: overwrite files of the same names; by default an existing file is left alone.

    Returns:
      ``(path, copied)`` for each sample, in the order of :data:`FILES`, then the credit file:
      where it is in ``out``, and whether it was copied (False: a file already there was kept).

    Raises:
      ValueError: ``out`` exists and is not a folder.
    """
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {str(out)!r} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    done = []
    for file in [*FILES.values(), CREDIT]:
        target = out / file
        copied = force or not target.exists()
        if copied:
            shutil.copyfile(_HERE / file, target)
        done.append((target, copied))
    return done

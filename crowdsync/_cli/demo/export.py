"""``crowdsync export``: the demo crowd's chosen characters as BVH and glTF files."""

from __future__ import annotations

import pathlib

import jax
import numpy as np

from ...export import FORMATS as EXPORT_FORMATS
from .clips import builtin_demo_clips
from .progress import FIRST_COMPILE_S, StageProgress, say
from .traffic import DEMO_SLOTS, demo_crowd


def export_demo_crowd(picks, *, crowd: int = 1000, seconds: float = 10.0, fps: float = 60.0,
                      seed: int = 0, formats=EXPORT_FORMATS, out="crowdsync-export",
                      constraints: bool = True, progress: bool = True) -> list[pathlib.Path]:
    """Runs the demo's crowd and writes the chosen characters as BVH and/or glTF files.

    The crowd, its random traffic and its characters' sizes are the demo's for the same
    ``crowd``, ``fps`` and ``seed``. The chosen characters are posed by the rotation pose
    stage (:func:`crowdsync.pose.pose_frames`: the synchronized blend, bones at their rest
    lengths; the root integrated from the blend, starting at the origin facing +z), their
    planted feet held by the support constraints (:func:`crowdsync.pose.constrain_clip` driven by
    the synchronized support, contacts filling its flight and the neutral stand's frames,
    then local rotations refitted to the constrained joints, which keeps every bone's
    length) unless ``constraints`` is False, and written in metres, y up: ``character_<i>.bvh`` each (centimetres in the file, as
    Blender reads by default) and one ``crowd.glb`` with a skeleton per character.

    Args:
      picks: character indices in ``[0, crowd)``.
      crowd: ``N``, the demo crowd's size.
      seconds, fps, seed: as for the demo.
      formats: a subset of ``("bvh", "gltf")``.
      out: the folder (created).
      constraints: apply the support constraints (else the raw synchronized blend).
      progress: progress lines on stderr.

    Returns:
      The files written.
    """
    from ..._engine import validate as V
    from ...export import export_characters

    n = V.check_int("--crowd", crowd, minimum=1)
    seconds = V.check_float("--seconds", seconds, positive=True)
    fps = V.check_float("--fps", fps, positive=True)
    seed = V.check_int("--seed", seed)
    picks = [V.check_int("--characters", c, minimum=0) for c in picks]
    if not picks:
        raise ValueError("--characters: expected at least one index, got none")
    bad = [c for c in picks if c >= n]
    if bad:
        raise ValueError(f"--characters: expected indices in [0, {n}) (--crowd {n}), got {bad[0]}")
    picks = sorted(set(picks))
    formats = tuple(formats)
    for f in formats:
        if f not in EXPORT_FORMATS:
            raise ValueError(f"--format: expected bvh or gltf, got {f!r}")
    clips = builtin_demo_clips()
    frames = max(1, int(round(seconds * fps)))
    dt = 1.0 / fps
    slots = DEMO_SLOTS
    crowd_, _, scale, traffic = demo_crowd(clips, n, fps, seed, 32)   # the demo's default --sample
    say(f"running the demo crowd ({n:,} characters, {frames} frames; the first run compiles "
        f"for about {FIRST_COMPILE_S['crowd']} s)", progress)
    keep = ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate", "support")
    rec = {k: [] for k in keep}
    state = crowd_.init()
    status = np.zeros((n, slots), np.int8)
    joined = None
    work = frames * len(picks)
    bar = StageProgress("export", {"crowd": frames * n, "pose": work, "lock": work if constraints else 0,
                                   "write": work}, enabled=progress)
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        state, fr = crowd_.step(state, crowd_.commands(**kw) if kw is not None else None, dt)
        got = jax.device_get({f: getattr(fr, f) for f in keep + ("status", "joined", "dropped")})
        status, joined = got["status"], got["joined"]
        traffic.issued[(joined & (traffic.issued >= 0)) | got["dropped"]] = -1
        for f in keep:
            rec[f].append(got[f][picks])
        bar.update("crowd", k + 1, frames)
    frames_ = type("Frames", (), {f: np.stack(v) for f, v in rec.items()})()
    try:
        return export_characters(clips.library, frames_, dt, out, names=[f"character_{c}" for c in picks],
                                 scale=scale[picks], formats=formats, constraints=constraints, slots=slots,
                                 say=(lambda m: bar.message(m)) if progress else None, progress=bar.update)
    finally:
        bar.close()

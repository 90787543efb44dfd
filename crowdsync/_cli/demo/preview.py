"""``preview.gif``: the same characters side by side, naive crossfade against crowdsync.

One row per character, one column per version (naive crossfade, synchronized,
synchronized + support lock). Each cell shows the stick figure from the side and, under
it, the footprints it left on the floor over the last two seconds seen from above
(moving with the character): a planted foot leaves one mark per step, a sliding one a red
streak. The header gives the support the cell's blend stands on this frame, ``ERR`` in red
when one clip plants the right foot while another plants the left. Drawn with Pillow
straight into a fixed palette (no colour quantization per frame).
"""

from __future__ import annotations

import numpy as np

from ..._engine.algebra import Phase
from ...pose import GMD_HEIGHT, GMD_SPEED
from .clips import DemoClips
from .progress import Progress

PALETTE = [(255, 255, 255), (0, 0, 0), (110, 110, 110), (200, 200, 200), (33, 113, 181), (230, 85, 13),
           (222, 45, 38), (49, 163, 84), (158, 202, 225), (253, 174, 107), (161, 217, 155), (218, 218, 235),
           (70, 70, 70), (150, 150, 150)]
"""The GIF's colours: white, black, greys, left leg blue, right leg orange, sliding red,
planted green, then the phase colours DS, RS, LS, FL (ERR is the sliding red)."""
WHITE, BLACK, GREY, LIGHT, LEFT, RIGHT, RED, GREEN = range(8)
PHASE_INK = {int(Phase.DS): 8, int(Phase.RS): 9, int(Phase.LS): 10, int(Phase.FL): 11, int(Phase.ERR): RED}
SHORT = {"synchronized + support lock": "sync + support lock"}
"""Column headers that would not fit their cell."""
TRAIL_S = 2.0
"""Seconds of footprints kept under each figure."""


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow < 10.1
        return ImageFont.load_default()


def _path_axes(root: np.ndarray) -> np.ndarray:
    """The unit direction of travel of ``float[F, 2]`` (its main axis, pointing forward)."""
    d = root - root.mean(axis=0)
    if root.shape[0] < 2 or np.abs(d).max() < 1e-6:
        return np.array([1.0, 0.0])
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    along = vt[0]
    return -along if np.dot(root[-1] - root[0], along) < 0 else along


def write_gif(path, clips: DemoClips, versions: dict, sample_idx, picks, fps: float, frames,
              progress: bool = True, *, gif_fps: int = 10, cell=(200, 140), strip=56) -> None:
    """Writes ``preview.gif`` (module docstring) over ``frames = (first, stop)``.

    Args:
      versions: ``{label: Version}``; the naive crossfade, synchronized and synchronized +
        support lock are drawn when present (else the first three).
      picks: ``[(index into the sample, quantile or None)]`` one row each.
    """
    from PIL import Image, ImageDraw

    wanted = [k for k in ("naive crossfade", "synchronized", "synchronized + support lock") if k in versions]
    cols_v = {k: versions[k] for k in (wanted or list(versions)[:3])}
    g0, g1 = frames
    g1 = min(g1, next(iter(versions.values())).positions.shape[1])
    step = max(1, int(round(fps / gif_fps)))
    ks = np.arange(g0, g1, step)
    who = [j for j, _ in picks]
    bones = [(j, p) for j, p in enumerate(clips.parents) if p >= 0]
    ft = clips.feet
    left = {ft.left_hip, ft.left_knee, ft.left_ankle, ft.left_toe} - {-1}
    right = {ft.right_hip, ft.right_knee, ft.right_ankle, ft.right_toe} - {-1}
    ink = [LEFT if j in left else (RIGHT if j in right else BLACK) for j, _ in bones]
    feet = [j for j in (ft.left_toe, ft.right_toe) if j >= 0] or [ft.left_ankle, ft.right_ankle]
    floor = 0.0 if clips.floor is not None else float(min(
        np.min(v.positions[who][:, g0:g1, feet, 1]) for v in cols_v.values()))
    height = max(float(np.max(v.positions[who][:, g0:g1, :, 1])) for v in cols_v.values()) - floor
    cw, ch = cell
    header = 34
    row_h = header + ch + strip
    rows, cols = len(who), len(cols_v)
    legend_h = 34
    width, total_h = cw * cols, row_h * rows + legend_h
    scale = (ch - 12) / (max(height, 1.0) * 1.05)
    font, small = _font(12), _font(10)
    trail = int(round(TRAIL_S * fps))

    prep = []
    for v in cols_v.values():
        pos, root, head = v.positions[who], v.root[who], v.heading[who]
        rel = pos[..., [0, 2]] - root[..., None, :]
        fwd = rel[..., 0] * np.sin(head)[..., None] + rel[..., 1] * np.cos(head)[..., None]
        side = np.stack([fwd, pos[..., 1] - floor], -1)                 # [R, F, J, 2]
        toe = pos[:, :, feet][..., [0, 2]]                                # [R, F, 2, 2]
        sp = np.zeros(toe.shape[:3])
        sp[:, 1:] = np.linalg.norm(np.diff(toe, axis=1), axis=-1) * fps
        contact = (pos[:, :, feet, 1] - floor) < GMD_HEIGHT
        axes = [_path_axes(root[r, g0:g1]) for r in range(len(who))]
        prep.append((side, toe, sp, contact, root, axes))

    pal = sum((list(c) for c in PALETTE), []) + [0] * (768 - 3 * len(PALETTE))
    base = Image.new("P", (width, total_h), WHITE)
    base.putpalette(pal)
    d = ImageDraw.Draw(base)
    for r, (j, q) in enumerate(picks):
        for c, (label, v) in enumerate(cols_v.items()):
            x0, y0 = c * cw, r * row_h
            d.rectangle([x0, y0, x0 + cw - 1, y0 + row_h - 1], outline=LIGHT)
            d.text((x0 + 5, y0 + 3), SHORT.get(label, label), fill=BLACK, font=font)
            why = "the conflict shown above" if q is None else f"p{round(100 * q)} of gain"
            d.text((x0 + 5, y0 + 18), f"char {int(sample_idx[j])} ({why})", fill=12, font=small)
            d.line([x0 + 4, y0 + header + ch, x0 + cw - 4, y0 + header + ch], fill=LIGHT)
    ly = total_h - legend_h + 4
    d.text((6, ly), "left leg", fill=LEFT, font=small)
    d.text((56, ly), "right leg", fill=RIGHT, font=small)
    d.text((112, ly), f"foot: green planted, red sliding (toe < {100 * GMD_HEIGHT:g} cm above "
           f"{'y = 0' if clips.floor is not None else 'lowest foot'}, > {GMD_SPEED:g} m/s)", fill=12, font=small)
    d.text((6, ly + 15), f"under each figure: its footprints of the last {TRAIL_S:g} s from above; "
           "top right: its support (ERR: RS with LS)", fill=12, font=small)

    bar = Progress(len(ks), "preview", enabled=progress)
    images = []
    for n_k, k in enumerate(ks):
        im = base.copy()
        d = ImageDraw.Draw(im)
        for r in range(rows):
            for c, v in enumerate(cols_v.values()):
                side, toe, sp, contact, root, axes = prep[c]
                x0, y0 = c * cw, r * row_h
                ph = int(v.support[who[r], k])
                d.rectangle([x0 + cw - 38, y0 + 4, x0 + cw - 6, y0 + 18], fill=PHASE_INK.get(ph, LIGHT))
                d.text((x0 + cw - 34, y0 + 5), Phase(ph).name, fill=WHITE if ph == int(Phase.ERR) else BLACK,
                       font=small)
                ox, oy = x0 + cw / 2, y0 + header + ch - 8                 # the floor line
                d.line([x0 + 4, oy, x0 + cw - 4, oy], fill=GREY)
                xy = side[r, k]
                px, py = ox + xy[:, 0] * scale, oy - xy[:, 1] * scale
                for (jj, pp), col in zip(bones, ink):
                    d.line([px[jj], py[jj], px[pp], py[pp]], fill=col, width=2)
                for f_i, jf in enumerate(feet):
                    slide = contact[r, k, f_i] and sp[r, k, f_i] > GMD_SPEED
                    col = RED if slide else (GREEN if contact[r, k, f_i] else GREY)
                    d.ellipse([px[jf] - 3, py[jf] - 3, px[jf] + 3, py[jf] + 3], fill=col)
                # Footprints from above, moving with the character (it walks to the right).
                along = axes[r]
                across = np.array([-along[1], along[0]])
                sy = y0 + header + ch + strip / 2
                lo = max(0, k - trail)
                rel = toe[r, lo:k + 1] - root[r, k]
                u, w = rel @ along, rel @ across
                for f_i in range(len(feet)):
                    on = contact[r, lo:k + 1, f_i]
                    fast = sp[r, lo:k + 1, f_i] > GMD_SPEED
                    for uu, ww, sl in zip(u[on, f_i], w[on, f_i], fast[on]):
                        x = ox + uu * scale * 0.5
                        y = sy - ww * scale * 0.5
                        if x0 + 2 < x < x0 + cw - 2:
                            d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=RED if sl else (LEFT, RIGHT)[f_i % 2])
        images.append(im)
        bar.update(n_k + 1)
    bar.close()
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / gif_fps), loop=0,
                   optimize=False)

"""``preview.gif``: stick figures of the sampled characters, drawn with Pillow."""

from __future__ import annotations

import numpy as np

from .clips import DemoClips
from .progress import Progress

LEG_COLORS = {"left": (33, 113, 181), "right": (230, 85, 13)}
"""Left leg blue, right leg orange in the preview (red is kept for sliding feet)."""


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow < 10.1
        return ImageFont.load_default()


def write_gif(path, clips: DemoClips, versions: dict, sample_idx, picks, fps: float, seconds: float,
              progress: bool = True, *, gif_fps: int = 12, cell=(200, 230)) -> None:
    """Stick figures seen from the side, one row per version, one column per character.

    Drawn with Pillow (a few milliseconds a frame). Each cell's header names the version,
    the character, why it was picked (its quantile of the skating gain) and its skating
    ratio; the bottom band explains the colours.
    """
    from PIL import Image, ImageDraw

    step = max(1, int(round(fps / gif_fps)))
    first = next(iter(versions.values()))
    last = min(first.positions.shape[1], int(round(seconds * fps)))
    ks = np.arange(0, last, step)
    who = [j for j, _ in picks]
    bones = [(j, p) for j, p in enumerate(clips.parents) if p >= 0]
    ft = clips.feet
    left = {ft.left_hip, ft.left_knee, ft.left_ankle, ft.left_toe} - {-1}
    right = {ft.right_hip, ft.right_knee, ft.right_ankle, ft.right_toe} - {-1}
    colors = [LEG_COLORS["left"] if j in left else (LEG_COLORS["right"] if j in right else (0, 0, 0))
              for j, _ in bones]
    feet = [j for j in (ft.left_toe, ft.right_toe) if j >= 0] or [ft.left_ankle, ft.right_ankle]
    floor = 0.0 if clips.floor is not None else float(min(
        np.min(v.positions[who][..., 1]) for v in versions.values()))
    height = max(float(np.max(v.positions[who][..., 1])) for v in versions.values()) - floor
    height = max(height, 1.0) * 1.1
    cw, ch = cell
    header, legend_h = 44, 40
    rows, cols = len(versions), len(who)
    width, total_h = cw * cols, (ch + header) * rows + legend_h
    scale = (ch - 14) / (height + 0.1)
    font, small = _font(12), _font(10)

    views, travel, speeds = [], [], []
    for v in versions.values():
        pos, root, head = v.positions[who], v.root[who], v.heading[who]
        rel = pos[..., [0, 2]] - root[..., None, :]
        fwd = rel[..., 0] * np.sin(head)[..., None] + rel[..., 1] * np.cos(head)[..., None]
        views.append(np.stack([fwd, pos[..., 1] - floor], -1))
        travel.append(np.concatenate([np.zeros((len(who), 1)),
                                      np.cumsum(np.linalg.norm(np.diff(root, axis=1), axis=-1), 1)], 1))
        sp = np.zeros(pos[..., 0].shape)
        sp[:, 1:] = np.linalg.norm(np.diff(pos[..., [0, 2]], axis=1), axis=-1) * fps
        speeds.append(sp)

    base = Image.new("RGB", (width, total_h), "white")
    d = ImageDraw.Draw(base)
    for r, (label, v) in enumerate(versions.items()):
        for c, (j, q) in enumerate(picks):
            x0, y0 = c * cw, r * (ch + header)
            d.rectangle([x0, y0, x0 + cw - 1, y0 + header + ch - 1], outline=(200, 200, 200))
            d.text((x0 + 6, y0 + 4), label, fill=(0, 0, 0), font=font)
            d.text((x0 + 6, y0 + 20), f"char {int(sample_idx[j])} (p{round(100 * q)} of gain), "
                                      f"skating {float(v.ratio[j]):.2f}", fill=(70, 70, 70), font=small)
    ly = total_h - legend_h + 6
    d.text((6, ly), "left leg", fill=LEG_COLORS["left"], font=small)
    d.text((60, ly), "right leg", fill=LEG_COLORS["right"], font=small)
    d.text((125, ly), "foot dot: green planted, red sliding (< 5 cm, > 0.5 m/s)", fill=(60, 60, 60), font=small)
    d.text((6, ly + 16), "characters at evenly spaced quantiles of the skating gain (median for one)",
           fill=(60, 60, 60), font=small)

    bar = Progress(len(ks), "preview", enabled=progress)
    images = []
    for n_k, k in enumerate(ks):
        im = base.copy()
        d = ImageDraw.Draw(im)
        for r in range(rows):
            for c in range(cols):
                ox = c * cw + cw / 2
                oy = r * (ch + header) + header + ch - 10     # the floor line
                d.line([c * cw + 4, oy, c * cw + cw - 4, oy], fill=(110, 110, 110), width=1)
                off = -np.mod(travel[r][c, k], 0.25)
                for m in off + np.arange(-1.25, 1.5, 0.25):
                    if abs(m) < (cw / 2 - 6) / scale:
                        d.line([ox + m * scale, oy, ox + m * scale, oy + 4], fill=(150, 150, 150))
                xy = views[r][c, k]
                px = ox + xy[:, 0] * scale
                py = oy - xy[:, 1] * scale
                for (jj, pp), col in zip(bones, colors):
                    d.line([px[jj], py[jj], px[pp], py[pp]], fill=col, width=2)
                for jf in feet:
                    slide = xy[jf, 1] < 0.05 and speeds[r][c, k, jf] > 0.5
                    fill = (222, 45, 38) if slide else (49, 163, 84)
                    d.ellipse([px[jf] - 3, py[jf] - 3, px[jf] + 3, py[jf] + 3], fill=fill)
        images.append(im.convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
        bar.update(n_k + 1)
    bar.close()
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / gif_fps), loop=0)


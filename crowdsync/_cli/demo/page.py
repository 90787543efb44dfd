"""``index.html``: the metrics table and the figures with their captions."""

from __future__ import annotations

import html

from ...pose import CONSTRAINED
from .progress import ENGINES


def write_html(out, metrics, files):
    m = metrics
    sk = m["skating"]
    d = m["start_delay_s"]
    c = m["counts"]
    ms = m["ms_per_frame"]
    rows = [
        ("characters", f"{m['characters']:,}"),
        ("frames", f"{m['frames']} at {m['fps']:g} fps ({m['seconds']:g} s)"),
        ("clips", html.escape(", ".join(m["clips"]))),
        ("crowd step, ms per frame (median / p90)", f"{ms['median']:.2f} / {ms['p90']:.2f}"),
        ("compile (apart)", f"{m['compile_s']:.1f} s"),
        ("crowd engine", m.get("engine", ENGINES[False])),
        ("character-frames per second", f"{m['character_frames_per_s']:,.0f}"),
        (f"foot-skating ratio, synchronized ({sk['sample_characters']} characters)",
         f"{sk['sync']['ratio_mean']:.4f}"),
        ("foot-skating ratio, naive crossfade", f"{sk['naive']['ratio_mean']:.4f}"),
        ("sliding speed in contact, synchronized", f"{sk['sync']['sliding_cm_s']:.2f} cm/s"),
        ("sliding speed in contact, naive crossfade", f"{sk['naive']['sliding_cm_s']:.2f} cm/s"),
        *((f"{label}: GMD ratio at y = 0 / at the lowest toe, planted-foot slide"
           + (", pops at release" if "pops" in row else ""),
           f"{row['ratio_y0']:.4f} / {row['ratio_window']:.4f}, {row['slide_cm_s']:.2f} cm/s"
           + (f", {row['pops']} of {row['releases']}" if "pops" in row else ""))
          for label, row in ((lb, m["constraints"][lb]) for _, _, lb in CONSTRAINED)),
        ("frames blending RS with LS, synchronized", f"{100 * m['incompatible_blend_frames']['sync']:.2f} %"),
        ("frames blending RS with LS, naive crossfade", f"{100 * m['incompatible_blend_frames']['naive']:.2f} %"),
        ("start delay (median / p95 / max)", f"{d['median']:.3f} / {d['p95']:.3f} / {d['max']:.3f} s"),
        ("starts / stops / joins", f"{c['starts']} / {c['stops']} / {c['joins']}"),
        ("dropped starts", str(c["dropped_starts"])),
        ("releases (character-frames)", str(c["releases"])),
        ("clamps (character-frames)", str(c["clamps"])),
        ("overflows (character-frames)", str(c["overflows"])),
    ]
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    tlm = m.get("timeline", {})
    why = tlm.get("chosen_because", "")
    win = tlm.get("window_s", [0.0, 0.0])
    captions = {
        "timeline.png": f"How synchronization works, on character {tlm.get('character')} ({why}). "
                        "Each slot's actions step by step, coloured by the support phase they show "
                        "(DS both feet, RS right, LS left, FL flight); hatched: an element held "
                        "(enlarged) until the feet agree; arrow: a start delayed to a compatible step; "
                        "black line: the blend weight. The crowdsync support row is what the "
                        "synchronized blend stands on; the naive-crossfade row is what the same clips "
                        "with the same weights would combine to, played at their own clocks: red ERR "
                        "where one clip plants the right foot while another plants the left. "
                        f"Shaded: the window of the next two figures ({win[0]:.1f}-{win[1]:.1f} s).",
        "warp.png": "The time warp of the slot that held, over the shaded window: motion time "
                    "against real time (knots at step boundaries, linear warp, smoothed warp, the "
                    "clip's own clock), and below, its speed dτ/dt: below 1 the clip is slowed or "
                    "held, above 1 hurried, so the hold shows as a dip (the paper's Figure 10).",
        "footprints.png": "The same character's feet traced on the floor from above over the window, "
                          "each version side by side: raw synchronized and naive crossfade, then "
                          "synchronized with the support lock its synchronized support drives, and "
                          "naive with the lock driven by contacts detected on its pose (left foot "
                          "blue, right orange; a dot per frame in contact; ringed red where a foot "
                          "in contact slides faster than 0.5 m/s).",
        "feet.png": f"Foot heights and horizontal foot speed in contact of character "
                    f"{m.get('feet_character')}: {m.get('feet_character_rule', '')} (the paper's Figure 12).",
        "skating.png": "GMD foot-skating ratio of every sampled character, every version.",
        "preview.gif": "Stick figures seen from the side, one row per version; characters at evenly "
                       "spaced quantiles of the skating gain (naive + contact lock minus synchronized "
                       "+ support lock), so neither "
                       "the best nor the worst case. Left leg blue, right leg orange; a foot dot "
                       "turns red when it slides on the floor (below 5 cm, faster than 0.5 m/s).",
        "delays.png": "Start delays: from each start request to its join.",
    }
    order = ("timeline.png", "warp.png", "footprints.png", "preview.gif", "feet.png", "skating.png",
             "delays.png")
    figs = "\n".join(
        f'<figure><img src="{f}" alt="{html.escape(f)}"><figcaption>{html.escape(captions[f])}'
        f"</figcaption></figure>" for f in order if f in files)
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>crowdsync demo report</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }}
table {{ border-collapse: collapse; margin-bottom: 2em; }}
th, td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: left; }}
th {{ background: #f3f3f3; font-weight: normal; }}
figure {{ margin: 0 0 2em 0; }}
img {{ max-width: 100%; border: 1px solid #ddd; }}
figcaption {{ font-size: 90%; color: #555; }}
</style>
</head>
<body>
<h1>crowdsync demo</h1>
<p>{m['characters']:,} characters switching between the clips at random, synchronized by
crowdsync's crowd engine, against a naive crossfade of the same clips with the same blend
weights, each raw and with the support constraints (a planted foot held where it touched
down, the root following the support, the other planted leg by two-bone IK). Machine: {html.escape(m['machine'])}. Figures are in <a href="metrics.json">metrics.json</a>.</p>
<table>
{table}
</table>
{figs}
</body>
</html>
"""
    (out / "index.html").write_text(page)


"""``index.html``: the metrics table and the figures with their captions."""

from __future__ import annotations

import html

from ...pose import CONSTRAINED
from .progress import ENGINES


def _warp_caption(tlm, who, rates) -> str:
    """What ``warp.png`` shows, with the rates measured in it."""
    clips = ", ".join(tlm.get("warp_clips", [])) or "its clips"
    text = (f"Character {who}, slot {tlm.get('warp_slot', '?')} ({clips}): its clip time against real time "
            "over the window above, as the naive crossfade plays it (its own clock, dashed) and as "
            "crowdsync plays it (warped); below, crowdsync's speed dτ/dt (1: the clip's own pace, "
            "above 1 hurried, below 1 slowed so that its steps line up with the other clips').")
    lo, hi = tlm.get("warp_rate_min"), tlm.get("warp_rate_max")
    if lo is not None:
        text += f" While the slot has weight here, dτ/dt runs from {lo:.2f} to {hi:.2f}."
    if rates and rates.get("in_range_share") is not None:
        a, b = rates["range"]
        text += (f" Over every sampled character's blended frames, {100 * rates['in_range_share']:.1f} % of "
                 f"the weighted slots play within [{a:g}, {b:g}] (min {rates['min']:.2f}, max {rates['max']:.2f}).")
    return text


def write_html(out, metrics, files):
    m = metrics
    sk = m["skating"]
    d = m["start_delay_s"]
    c = m["counts"]
    ms = m["ms_per_frame"]
    rows = [
        ("characters", f"{m['characters']:,}"),
        ("frames", f"{m['frames']} at {m['fps']:g} fps ({m['seconds']:g} s)"),
        ("clips", html.escape(f"{m['source']}: " + ", ".join(m["clips"]))),
        ("crowd step, ms per frame (median / p90)", f"{ms['median']:.2f} / {ms['p90']:.2f}"),
        ("compile (apart)", f"{m['compile_s']:.1f} s"),
        ("crowd engine", m.get("engine", ENGINES[False])),
        ("character-frames per second", f"{m['character_frames_per_s']:,.0f}"),
        (f"foot-skating ratio above {sk['floor']}, synchronized ({sk['sample_characters']} characters)",
         f"{sk['sync']['ratio_mean']:.4f}"),
        (f"foot-skating ratio above {sk['floor']}, naive crossfade", f"{sk['naive']['ratio_mean']:.4f}"),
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
    win = tlm.get("window_s", [0.0, 0.0])
    datum = sk["floor"]
    who = tlm.get("character")
    conflicts = (f"{tlm.get('sampled_characters_with_naive_conflict', 0)} of the "
                 f"{tlm.get('sampled_characters', 0)} sampled characters have naive RS + LS frames")
    if tlm.get("naive_conflict"):
        why = (f"{conflicts[0].upper() + conflicts[1:]}; of their conflicts, this one is picked first for "
               "a delayed start of the clips involved, then for slowing them.")
    else:
        why = (f"None of the {tlm.get('sampled_characters', 0)} sampled characters' naive crossfades blends "
               "RS with LS in this run (a longer run or a larger sample has them), so the longest "
               "delayed start is shown instead.")
    captions = {
        "timeline.png": f"{tlm.get('shows', '')}. Each slot's clip ({win[0]:.1f}-{win[1]:.1f} s) "
                        "coloured by the support phase it shows (DS both feet, RS right, LS left, FL "
                        "flight), black line its blend weight, and the support the blend stands on. "
                        "Above: the naive crossfade, every clip at its own clock from its request (red "
                        "ERR: one clip plants the right foot while another plants the left). Below: "
                        f"crowdsync with the same commands and weights. {why}",
        "warp.png": _warp_caption(tlm, who, m.get("rates")),
        "footprints.png": f"Character {who}'s feet on the floor from above over the same window, one panel "
                          "per version: a planted foot leaves one dot per step, a sliding one a streak "
                          f"ringed red (in contact: toe below 5 cm above {datum}; sliding: faster than "
                          "0.5 m/s).",
        "feet.png": f"Foot heights above {datum} and horizontal foot speed in contact of character "
                    f"{m.get('feet_character')}: {m.get('feet_character_rule', '')} (the paper's Figure 12).",
        "skating.png": f"GMD foot-skating ratio (toe below 5 cm above {datum}, faster than 0.5 m/s) of "
                       "every sampled character, every version.",
        "preview.gif": f"Naive crossfade, synchronized and synchronized + support lock side by side: first "
                       f"character {who} around the moment above, then characters at evenly spaced "
                       "quantiles of the skating gain (neither the best nor the worst case). Under each "
                       "figure its footprints from above (red: sliding); top right the support its blend "
                       "stands on (red ERR: right and left foot planted at once).",
        "delays.png": "Start delays of the whole crowd: from each start request to its join.",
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
<p>{m['characters']:,} characters switching at random between {html.escape(m['source'])}, synchronized by
crowdsync's crowd engine, against a naive crossfade of the same clips with the same blend
weights, each raw and with the support constraints (a planted foot held where it touched
down, the root following the support, the other planted leg by two-bone IK). Foot skating
is measured above {html.escape(datum)}{'' if datum == 'y = 0' else ' (user clips have no common floor)'}. Machine: {html.escape(m['machine'])}. Figures are in <a href="metrics.json">metrics.json</a>.</p>
<table>
{table}
</table>
{figs}
</body>
</html>
"""
    (out / "index.html").write_text(page)


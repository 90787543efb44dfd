"""Calibrating the contact thresholds on real CMU captures, checked on held-out clips.

Labels come from an independent rule: HumanML3D's displacement test
(:func:`crowdsync.motion._contacts.displacement_contacts`: at 20 fps a joint is still when it
moves less than sqrt(0.002) m per frame; a foot when its ankle or toe is). The two
thresholds of crowdsync's height-and-speed rule are fitted with optax (Adam, log
parameters, binary cross-entropy of the sigmoid version) on the training clips, starting
from deliberately poor values, and the hard rule's per-frame agreement with the labels is
reported before and after, on the training and on the held-out clips, beside the
package defaults. HumanML3D's rule has no height test, so it calls a foot held still in
the air a contact: the hop clips (``--extra``) are listed for information only.

    python benchmarks/contacts.py [--mocap ../shared/mocap] [--steps 300]

Writes ``benchmarks/out/contacts.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

import numpy as np

import crowdsync
from crowdsync.motion import _contacts as ct
from crowdsync.motion._bvh import read_bvh

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _data import missing_clip  # noqa: E402

DEFAULT_MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", HERE.parents[1] / "shared" / "mocap"))
TRAIN = ["cmu_mb2/02_01", "cmu_mb2/07_01", "cmu_mb2/02_03", "cmu_mb2/09_01", "cmu_mb2/02_04"]
HELD_OUT = ["cmu_mb2/02_02", "cmu_mb2/12_01", "cmu_amc2bvh/02_01", "cmu_mb2/09_02",
            "cmu_mb2/02_05", "cmu_mb2/01_01"]
EXTRA = ["cmu_mb2/49_03", "cmu_max/131_03"]


def _pooled(rows, key):
    frames = np.array([r["frames"] for r in rows], np.float64)
    values = np.array([r[key] for r in rows], np.float64)
    return float((values * frames).sum() / frames.sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", type=pathlib.Path, default=DEFAULT_MOCAP, help="shared mocap folder")
    ap.add_argument("--train", nargs="+", default=TRAIN, help="training clips (folder/stem)")
    ap.add_argument("--held-out", nargs="+", default=HELD_OUT, help="held-out clips")
    ap.add_argument("--extra", nargs="*", default=EXTRA, help="clips reported only")
    ap.add_argument("--init", nargs=2, type=float, default=(0.1, 0.5), metavar=("HEIGHT", "SPEED"),
                    help="starting thresholds (leg lengths, leg lengths per second)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--lr", type=float, default=0.05, help="Adam learning rate")
    ap.add_argument("--sharpness", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="5 Adam steps, no extra clips")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out" / "contacts.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.extra = 5, []

    names = list(dict.fromkeys(args.train + args.held_out + args.extra))
    motions, labels = {}, {}
    for rel in names:
        path = args.mocap / f"{rel}.bvh"
        if not path.exists():
            raise missing_clip(path)
        motions[rel] = read_bvh(path)
        labels[rel] = ct.displacement_contacts(motions[rel])

    t0 = time.perf_counter()
    fit = ct.calibrate_contacts([motions[r] for r in args.train], [labels[r] for r in args.train],
                                init=tuple(args.init), steps=args.steps, learning_rate=args.lr,
                                sharpness=args.sharpness)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    ct.calibrate_contacts([motions[r] for r in args.train], [labels[r] for r in args.train],
                          init=tuple(args.init), steps=args.steps, learning_rate=args.lr,
                          sharpness=args.sharpness)
    second = time.perf_counter() - t0

    settings = {"init": tuple(args.init), "default": (ct.DEFAULT_HEIGHT, ct.DEFAULT_SPEED),
                "calibrated": (fit.height, fit.speed)}
    rows = []
    for rel in names:
        split = "train" if rel in args.train else "held-out" if rel in args.held_out else "extra"
        m, y = motions[rel], labels[rel]
        row = {"clip": rel, "split": split, "frames": m.num_frames,
               "labelled_contact": float(y.mean())}
        for key, (h, s) in settings.items():
            row[key] = float(ct.contact_agreement([m], [y], height=h, speed=s)[0])
        phases = ct.detect_phases(m, height=fit.height, speed=fit.speed).phases
        row["phases"] = " ".join(crowdsync.Phase(int(p)).name for p in phases[:12]) + (
            " ..." if phases.size > 12 else "")
        rows.append(row)

    print(f"thresholds: init {args.init[0]:.3f} / {args.init[1]:.3f}, default "
          f"{ct.DEFAULT_HEIGHT:.3f} / {ct.DEFAULT_SPEED:.3f}, calibrated {fit.height:.3f} / "
          f"{fit.speed:.3f}  (height in leg lengths / speed in leg lengths per second)")
    print(f"fit: {args.steps} Adam steps, loss {fit.loss[0]:.4f} -> {fit.loss[-1]:.4f}; "
          f"{first:.2f} s with compilation, {second:.2f} s again")
    header = f"{'clip':<20} {'split':<9} {'frames':>6} {'contact':>7} {'init':>7} {'default':>7} {'calib.':>7}"
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['clip']:<20} {r['split']:<9} {r['frames']:>6} {r['labelled_contact']:>7.1%} "
              f"{r['init']:>7.1%} {r['default']:>7.1%} {r['calibrated']:>7.1%}")
    summary = {}
    for split in ("train", "held-out"):
        sel = [r for r in rows if r["split"] == split]
        summary[split] = {k: _pooled(sel, k) for k in settings}
        print(f"{'pooled ' + split:<30} {'':>7} {summary[split]['init']:>7.1%} "
              f"{summary[split]['default']:>7.1%} {summary[split]['calibrated']:>7.1%}")
    locomotion = [r for r in rows if r["split"] == "held-out" and "02_05" not in r["clip"]
                  and "01_01" not in r["clip"]]
    if locomotion:
        summary["held-out walks and runs"] = {k: _pooled(locomotion, k) for k in settings}
        print(f"{'pooled held-out walks/runs':<30} {'':>7} "
              + " ".join(f"{summary['held-out walks and runs'][k]:>7.1%}" for k in settings))

    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "contacts",
        "labels": "HumanML3D displacement rule (20 fps, 0.002 m^2, ankle or toe)",
        "machine": {"node": platform.node(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "crowdsync": crowdsync.__version__},
        "fit": {"steps": args.steps, "learning_rate": args.lr, "sharpness": args.sharpness,
                "init": list(args.init), "height": fit.height, "speed": fit.speed,
                "loss_first": float(fit.loss[0]), "loss_last": float(fit.loss[-1]),
                "train_agreement_before": fit.agreement_before,
                "train_agreement_after": fit.agreement_after,
                "seconds_with_compile": first, "seconds": second},
        "defaults": {"height": ct.DEFAULT_HEIGHT, "speed": ct.DEFAULT_SPEED},
        "clips": rows,
        "pooled": summary,
    }
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

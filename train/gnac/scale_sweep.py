"""Accuracy against object scale: runs `trigrasp eval --set raw --roi-policy sweep` on both
splits and writes the plot `docs/img/scale-sweep.png` and the markdown table it prints.

    cd train && python -m gnac.scale_sweep [--trigrasp ../target/release/trigrasp] [--weights W]

A window scale s (the ROI's side over the crops' 321 px window) shows objects at 1/s of the
training scale: 1.5 is the whole frame's height (what a user who sends the frame gets).
"""

from __future__ import annotations

import argparse
import re
import subprocess
from pathlib import Path

from .data import REPO_ROOT

ROW = re.compile(r"^scale (?P<scale>[\d.]+) \(ROI (?P<side>\d+) px\): triangle (?P<tri>[\d.]+)% \((?P<tk>\d+)/(?P<n>\d+)\), "
                 r"triangle strict (?P<strict>[\d.]+)% \((?P<sk>\d+)/\d+\), rectangle (?P<rect>[\d.]+)% \((?P<rk>\d+)/\d+\)$")


def sweep(trigrasp: str, split: str, weights: str | None) -> list[dict]:
    cmd = [trigrasp, "eval", "--split", split, "--set", "raw", "--roi-policy", "sweep", "--backend", "cpu"]
    if weights:
        cmd += ["--weights", weights]
    out = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout
    rows = [m.groupdict() for line in out.splitlines() if (m := ROW.match(line))]
    if not rows:
        raise SystemExit(f"no scale rows in the output of {' '.join(cmd)}:\n{out}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trigrasp", default=str(REPO_ROOT / "target" / "release" / "trigrasp"))
    ap.add_argument("--weights", default=None)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "img" / "scale-sweep.png")
    args = ap.parse_args()
    results = {split: sweep(args.trigrasp, split, args.weights) for split in ("iw", "ow")}

    print("| split | window scale (ROI side) | object scale | n | triangle | triangle strict | rectangle |")
    print("|---|---|---|---|---|---|---|")
    for split, rows in results.items():
        for r in rows:
            s = float(r["scale"])
            print(f"| {split} | {s:.2f} ({r['side']} px) | {1 / s:.2f} | {r['n']} | {r['tri']}% ({r['tk']}) "
                  f"| {r['strict']}% ({r['sk']}) | {r['rect']}% ({r['rk']}) |")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for split, rows in results.items():
        x = [1 / float(r["scale"]) for r in rows]
        for key, style in (("tri", "-"), ("strict", "--")):
            label = f"{split} {'triangle' if key == 'tri' else 'triangle strict'}"
            ax.plot(x, [float(r[key]) for r in rows], style, marker="o", label=label)
    ax.axvline(1.0, color="grey", lw=0.8)
    ax.axvline(321 / 480, color="grey", lw=0.8, ls=":")
    ax.text(321 / 480, ax.get_ylim()[0], " whole frame", fontsize=8)
    ax.set_xlabel("object scale relative to training (321 px window / ROI side)")
    ax.set_ylabel("top-1 accuracy on raw test frames (%)")
    ax.set_title("accuracy against object scale (trigrasp eval --set raw --roi-policy sweep)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"\nwrote {args.out.relative_to(REPO_ROOT)}")


if __name__ == "__main__":
    main()

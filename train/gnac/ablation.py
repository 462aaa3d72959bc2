"""The ASPP ablation (the paper's Table 1 on our data): the same network with no ASPP and with
rates [1,2,4,6], [1,3,6,9], [1,6,12,18], each trained with the same schedule on the ids that both
the image-wise and the object-wise split train on, validated on both test sets.

    cd train && python -m gnac.ablation --epochs 10 --milestones 5,7,9

Each variant is a run `runs/ablation-<variant>/` (metrics.csv, metrics.png, weights.safetensors +
.md card). When all are done (or with `--report-only`), it writes `docs/ablation.json` and the
loss/accuracy curves `docs/img/ablation.png`, and the results table into `docs/accuracy.md`;
it names the variant with the best mean triangle accuracy, and with `--ship` copies it to
`weights/gnac-mbv2.safetensors` (+ card): the committed model. Re-running skips variants whose run already finished (`--retrain` forces them).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import sys
from pathlib import Path

from . import train
from .data import REPO_ROOT
from .export import atomic_write, read_folded, save_tensors

VARIANTS = {"aspp1246": "1,2,4,6", "none": "", "aspp161218": "1,6,12,18", "aspp1369": "1,3,6,9"}
DOCS = REPO_ROOT / "docs"
SHIPPED = REPO_ROOT / "weights" / "gnac-mbv2.safetensors"


def run_dir(variant: str) -> Path:
    return train.RUNS_DIR / f"ablation-{variant}"


def weights_of(variant: str) -> Path:
    return run_dir(variant) / "weights.safetensors"


def finished(variant: str, epochs: int) -> bool:
    csv_path = run_dir(variant) / "metrics.csv"
    if not csv_path.exists() or not weights_of(variant).exists():
        return False
    rows = list(csv.DictReader(csv_path.open()))
    return bool(rows) and int(rows[-1]["epoch"]) >= epochs


def train_variant(variant: str, args) -> None:
    argv = ["--name", f"ablation-{variant}", "--split", "iw,ow", "--select", "last",
            "--aspp-rates", VARIANTS[variant], "--epochs", str(args.epochs),
            "--milestones", args.milestones, "--val-every", str(args.val_every),
            "--seed", str(args.seed), "--export", os.path.relpath(weights_of(variant)),
            "--model-id", f"gnac-mbv2-{variant}-v2"]
    if args.data:
        argv += ["--data", args.data]
    if (run_dir(variant) / "last.pt").exists() and not args.retrain:
        argv += ["--resume", "auto"]
    print(f"== {variant}: python -m gnac.train {' '.join(argv)}", flush=True)
    train.main(argv)


def ship(variant: str, command: str) -> None:
    """The variant's exported weights (same tensors) as the committed model, its card naming
    the shipped file."""
    cfg, tensors, meta = read_folded(weights_of(variant))
    card = json.loads(meta["trigrasp.card"])
    card["weights"] = str(SHIPPED.relative_to(REPO_ROOT))
    card["command"] = f"{command} (this variant's run: {card['command']})"
    save_tensors(tensors, cfg, SHIPPED, meta["trigrasp.model_id"], card)
    train.model_card(SHIPPED.with_suffix(".md"), card, cfg)
    print(f"shipped {variant} -> {SHIPPED.relative_to(REPO_ROOT)}")


def report(variants: list[str]) -> dict:
    """docs/ablation.json, docs/img/ablation.png and the table in docs/accuracy.md."""
    results = {}
    for v in variants:
        if not weights_of(v).exists():
            continue
        _, _, meta = read_folded(weights_of(v))
        card = json.loads(meta["trigrasp.card"])
        rows = list(csv.DictReader((run_dir(v) / "metrics.csv").open()))
        results[v] = {"aspp_rates": [int(r) for r in VARIANTS[v].split(",") if r],
                      "epochs": card["epoch"], "train_time_min": round(card["train_time_min"], 1),
                      "accuracy": card["accuracy"], "history": rows}
    if not results:
        raise SystemExit("no finished ablation variant to report")
    DOCS.mkdir(exist_ok=True)
    text = json.dumps(results, indent=1) + "\n"
    atomic_write(DOCS / "ablation.json", lambda tmp: Path(tmp).write_text(text))
    plot(results, DOCS / "img" / "ablation.png")
    best = max(results, key=lambda v: sum(a["triangle"] for a in results[v]["accuracy"].values()))
    write_results_table(results, best, DOCS / "accuracy.md")
    for v, r in results.items():
        accs = ", ".join(f"{k} triangle {a['triangle']:.2f}% rectangle {a['rectangle']:.2f}%"
                         for k, a in r["accuracy"].items())
        print(f"{v:>11}: {accs} ({r['epochs']} epochs, {r['train_time_min']} min)")
    print(f"best: {best} (mean triangle accuracy over IW and OW)")
    return results


def results_table(results: dict, best: str) -> str:
    """The markdown table of the ablation (exported files' figures, as the cards record them)."""
    lines = ["| variant | ASPP rates | IW triangle | IW rectangle | OW triangle | OW rectangle | epochs | training min |",
             "|---|---|---|---|---|---|---|---|"]
    for v, r in results.items():
        cells = []
        for kind in ("iw", "ow"):
            a = r["accuracy"].get(kind)
            cells += ([f"{a['triangle']:.2f}% ({a['triangle_k']}/{a['n']})",
                       f"{a['rectangle']:.2f}% ({a['rectangle_k']}/{a['n']})"] if a else ["-", "-"])
        rates = str(r["aspp_rates"]) if r["aspp_rates"] else "none"
        name = f"**{v}** (best)" if v == best else v
        lines.append(f"| {name} | {rates} | " + " | ".join(cells) + f" | {r['epochs']} | {r['train_time_min']} |")
    return "\n".join(lines)


def write_results_table(results: dict, best: str, path: Path) -> None:
    """Replaces the text between `<!-- ABLATION -->` and `<!-- /ABLATION -->` in `path`."""
    if not path.exists():
        return
    text = path.read_text()
    start, end = "<!-- ABLATION -->", "<!-- /ABLATION -->"
    if start not in text or end not in text:
        print(f"warning: {path} has no {start} ... {end} markers; table not written")
        return
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{start}\n{results_table(results, best)}\n{end}{tail}"
    atomic_write(path, lambda tmp: Path(tmp).write_text(new))


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for v, r in results.items():
        rows = r["history"]
        axes[0].plot([int(x["epoch"]) for x in rows], [float(x["loss"]) for x in rows], label=v)
        for ax, kind in zip(axes[1:], ("iw", "ow")):
            pts = [(int(x["epoch"]), float(x[f"triangle_{kind}"])) for x in rows if x.get(f"triangle_{kind}")]
            ax.plot([e for e, _ in pts], [a for _, a in pts], marker=".", label=v)
    axes[0].set_yscale("log")
    axes[0].set_title("training loss")
    for ax, kind in zip(axes[1:], ("iw", "ow")):
        ax.set_title(f"{kind} test: top-1 triangle accuracy (%)")
        ax.grid(alpha=0.3)
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.legend()
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=80))
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"subset of {list(VARIANTS)}, in order")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--milestones", default="5,7,9")
    ap.add_argument("--val-every", type=int, default=2)
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--data", default=None)
    ap.add_argument("--retrain", action="store_true", help="train finished variants again")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--ship", action="store_true",
                    help="copy the best variant to weights/gnac-mbv2.safetensors (+ card) after the report")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    if not args.report_only:
        for v in variants:
            if finished(v, args.epochs) and not args.retrain:
                print(f"== {v}: finished, skipped")
                continue
            train_variant(v, args)
            report(variants)  # after every variant, so a stopped session still leaves results
    results = report(variants)
    if args.ship:
        given = [a for a in (sys.argv[1:] if argv is None else argv) if a not in ("--report-only", "--retrain")]
        best = max(results, key=lambda v: sum(a["triangle"] for a in results[v]["accuracy"].values()))
        ship(best, "cd train && python -m gnac.ablation " + shlex.join(given))


if __name__ == "__main__":
    main()

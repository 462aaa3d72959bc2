"""Seeded 75/25 train/test splits over IMAGE ids, written to `train/splits/{iw,ow}.json`.

- iw (image-wise): the sorted image ids shuffled with `random.Random(seed)`; the first 25%
  (rounded) are the test set.
- ow (object-wise): the same over the object ids of `objects.txt` (each image id belongs to one
  object); every image of a test object is a test image.

The files are `{"seed": .., "kind": "iw"|"ow", "train": [ids], "test": [ids]}` with sorted
4-digit ids, covering every id of crops224/ and raw/; the Rust evaluator reads them too.
Run `python -m gnac.splits` (from train/) to (re)write them.
"""

from __future__ import annotations

import argparse
import json
import random
from pathlib import Path

from .data import REPO_ROOT, all_ids, read_objects, resolve_data_root

SPLITS_DIR = REPO_ROOT / "train" / "splits"
TEST_FRACTION = 0.25
DEFAULT_SEED = 42


def _split_keys(keys: list[str], seed: int) -> set[str]:
    """The test share of `keys` (sorted, then shuffled by `seed`)."""
    keys = sorted(keys)
    random.Random(seed).shuffle(keys)
    return set(keys[:round(TEST_FRACTION * len(keys))])


def make_split(root: Path, kind: str, seed: int = DEFAULT_SEED) -> dict:
    """The split of every image id under `root` as the JSON-ready dict."""
    ids = all_ids(root)
    if kind == "iw":
        test = _split_keys(ids, seed)
    elif kind == "ow":
        objects = read_objects(root)
        missing = [i for i in ids if i not in objects]
        if missing:
            raise KeyError(f"image ids without an object in objects.txt: {missing}")
        test_objects = _split_keys(sorted({objects[i] for i in ids}), seed)
        test = {i for i in ids if objects[i] in test_objects}
    else:
        raise ValueError(f"split kind must be iw or ow, not {kind!r}")
    return {"seed": seed, "kind": kind, "train": sorted(set(ids) - test), "test": sorted(test)}


def split_path(kind: str, splits_dir: Path = SPLITS_DIR) -> Path:
    return Path(splits_dir) / f"{kind}.json"


def read_split(kind_or_path: str | Path, splits_dir: Path = SPLITS_DIR) -> dict:
    """A split by kind (`iw`, `ow`) or by file path; checks that no id is on both sides."""
    p = Path(kind_or_path)
    path = p if p.suffix == ".json" else split_path(str(kind_or_path), splits_dir)
    split = json.loads(path.read_text())
    overlap = set(split["train"]) & set(split["test"])
    if overlap:
        raise ValueError(f"{path}: ids on both sides: {sorted(overlap)[:10]}")
    return split


def write_split(split: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    text = '{"seed": %d, "kind": "%s",\n "train": %s,\n "test": %s}\n' % (
        split["seed"], split["kind"], json.dumps(split["train"]), json.dumps(split["test"]))
    assert json.loads(text) == split
    path.write_text(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="Cornell folder (default ../shared/data/cornell from the repo root)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", type=Path, default=SPLITS_DIR)
    args = ap.parse_args()
    root = resolve_data_root(args.data)
    for kind in ("iw", "ow"):
        split = make_split(root, kind, args.seed)
        write_split(split, split_path(kind, args.out))
        print(f"{kind}: {len(split['train'])} train / {len(split['test'])} test image ids (seed {args.seed})")


if __name__ == "__main__":
    main()

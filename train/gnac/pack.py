"""Pack the Cornell copy into one file, for machines the `../shared` folder does not reach (a GPU
host receives the checkout alone): `train/packed/cornell.npz` (gitignored, data: never committed).

    python -m gnac.pack --out packed/cornell.npz      # from train/ (paths relative to train/)

The file is a plain `.npz` (no pickles): `index` is a JSON document (uint8 bytes) and `blob` the
concatenated image bytes. Every crops224 crop is stored as a JPEG (quality 95) with its label text
as read, every labelled raw frame as a JPEG with its `cpos.txt` text, and `objects.txt` as text.
`gnac.data.resolve_data_root` accepts such a file in place of the folder (`--data FILE` or
`gnac.train --packed FILE`) and yields the same `Sample`s (ids, names, labels identical; images up
to JPEG loss). Alongside, `--weights` copies the ImageNet MobileNetV2 `.pth` (not installed on the
GPU host) to `packed/`, where `gnac.pretrained` finds it through `GNAC_IMAGENET_WEIGHTS`.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

from .data import _CROP_RE, crop_ids, raw_ids, resolve_data_root

PACK_VERSION = 1


def _jpeg(path: Path, quality: int) -> bytes:
    with Image.open(path) as im:
        buf = io.BytesIO()
        im.convert("RGB").save(buf, format="JPEG", quality=quality, subsampling=0 if quality >= 90 else 2)
        return buf.getvalue()


def pack(root: Path, out: Path, quality: int = 95, raw_quality: int | None = None,
         ids: set[str] | None = None) -> int:
    """Write the packed file of `root` (only `ids` when given); returns its size in bytes."""
    raw_quality = quality if raw_quality is None else raw_quality
    chunks: list[bytes] = []
    offset = 0

    def add(data: bytes) -> tuple[int, int]:
        nonlocal offset
        chunks.append(data)
        offset += len(data)
        return offset - len(data), len(data)

    crops = []
    for f in sorted((root / "crops224" / "images").iterdir()):
        m = _CROP_RE.match(f.name)
        if not m or (ids is not None and m.group(1) not in ids):
            continue
        label = root / "crops224" / "labels" / f"{f.stem}.txt"
        off, n = add(_jpeg(f, quality))
        crops.append({"id": m.group(1), "name": f.stem, "off": off, "len": n,
                      "label": label.read_text() if label.exists() else None})
    raws = []
    for image_id in raw_ids(root):
        if ids is not None and image_id not in ids:
            continue
        off, n = add(_jpeg(root / "raw" / f"pcd{image_id}r.png", raw_quality))
        raws.append({"id": image_id, "name": f"pcd{image_id}r", "off": off, "len": n,
                     "label": (root / "raw" / f"pcd{image_id}cpos.txt").read_text()})
    objects = root / "objects.txt"
    index = {"version": PACK_VERSION, "source": str(root), "quality": quality, "raw_quality": raw_quality,
             "crops": crops, "raw": raws, "objects": objects.read_text() if objects.exists() else None}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, index=np.frombuffer(json.dumps(index).encode(), dtype=np.uint8),
             blob=np.frombuffer(b"".join(chunks), dtype=np.uint8))
    tmp.replace(out)
    return out.stat().st_size


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Pack the Cornell copy into one .npz (for a GPU host).")
    ap.add_argument("--data", default=None, help="Cornell folder (default ../shared/data/cornell from the repo root)")
    ap.add_argument("--out", type=Path, default=Path("packed/cornell.npz"), help="relative to the current directory")
    ap.add_argument("--quality", type=int, default=95, help="JPEG quality of the crops")
    ap.add_argument("--raw-quality", type=int, default=None, help="JPEG quality of the raw frames (default --quality)")
    ap.add_argument("--weights", action=argparse.BooleanOptionalAction, default=True,
                    help="also copy the ImageNet MobileNetV2 .pth beside --out")
    args = ap.parse_args(argv)
    root = resolve_data_root(args.data)
    size = pack(root, args.out, args.quality, args.raw_quality)
    print(f"{args.out}: {size} bytes ({size / 2**20:.1f} MiB), {len(crop_ids(root))} crop ids, "
          f"{len(raw_ids(root))} raw frames")
    if args.weights:
        from .pretrained import mobilenet_v2_weights_path
        src = mobilenet_v2_weights_path()
        dst = args.out.parent / src.name
        shutil.copyfile(src, dst)
        print(f"{dst}: {dst.stat().st_size} bytes ({dst.stat().st_size / 2**20:.1f} MiB, ImageNet MobileNetV2)")


if __name__ == "__main__":
    main()

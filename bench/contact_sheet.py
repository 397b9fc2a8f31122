"""A contact sheet of plane annotations over their images: one PNG with a grid of frames.

    .venv/bin/python bench/contact_sheet.py /work/data/labels_tum_fr1_rpy/annotations_train.json \\
        --out docs/images/tum_fr1_rpy_training_labels.png --count 8 --cols 4
    .venv/bin/python bench/contact_sheet.py /work/data/labels_7scenes/annotations.json \\
        --out /work/scratch/7scenes_raw.png --count 12      # 7-Scenes may not be shipped: not into the repo

Every plane (iscrowd 0) is filled with its own colour (alpha 0.45) and outlined; ignore regions (iscrowd 1)
are hatched grey. Each tile says the frame and how many planes it has (and how much of it is ignored). Frames are
taken evenly over the file (``--count``), or named with ``--frames`` (image ids). Image paths are relative to the
annotation file's folder unless ``--images`` says otherwise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.utils.io import read_json, read_rgb, write_image_atomic  # noqa: E402
from planesegnet.utils.rle import decode  # noqa: E402
from planesegnet.visualize import palette  # noqa: E402


def render_tile(rgb: np.ndarray, planes: list[np.ndarray], ignore: np.ndarray, *, width: int, caption: str
                ) -> np.ndarray:
    """(H, W, 3) image, plane masks, ignore mask -> (h, width, 3) tile with the caption on a bar at the top."""
    h, w = rgb.shape[:2]
    out = rgb.astype(np.float32)
    colours = palette(max(len(planes), 1)).astype(np.float32)
    # largest first, so small planes stay visible on top
    order = sorted(range(len(planes)), key=lambda k: -int(planes[k].sum()))
    for rank, k in enumerate(order):
        m = planes[k]
        out[m] = 0.55 * out[m] + 0.45 * colours[rank % len(colours)]
    if ignore is not None and ignore.any():
        yy, xx = np.mgrid[:h, :w]
        stripes = ((xx + yy) // 4) % 2 == 0
        out[ignore & stripes] = 0.35 * out[ignore & stripes] + 0.65 * 128.0
        out[ignore & ~stripes] = 0.8 * out[ignore & ~stripes] + 0.2 * 128.0
    out = np.clip(out, 0, 255).astype(np.uint8)
    for rank, k in enumerate(order):
        contours, _ = cv2.findContours(planes[k].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, (255, 255, 255), 1)
    scale = width / w
    tile = cv2.resize(out, (width, int(round(h * scale))), interpolation=cv2.INTER_AREA)
    bar = np.full((18, width, 3), 32, np.uint8)
    cv2.putText(bar, caption[:60], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, tile], 0)


def contact_sheet(annotations: Path, *, images: Path | None = None, count: int = 8, cols: int = 4,
                  tile_width: int = 320, frames=None) -> np.ndarray:
    data = read_json(annotations)
    root = images or annotations.parent
    imgs = data["images"]
    if frames:
        by_id = {im["id"]: im for im in imgs}
        chosen = [by_id[i] for i in frames]
    else:
        idx = np.linspace(0, len(imgs) - 1, min(count, len(imgs))).round().astype(int)
        chosen = [imgs[i] for i in idx]
    per_image: dict = {im["id"]: [] for im in chosen}
    for a in data["annotations"]:
        if a["image_id"] in per_image:
            per_image[a["image_id"]].append(a)
    tiles = []
    for im in chosen:
        rgb = read_rgb(root / im["file_name"])
        anns = per_image[im["id"]]
        planes = [decode(a["segmentation"]) for a in anns if not a.get("iscrowd", 0)]
        ignore = np.zeros(rgb.shape[:2], bool)
        for a in anns:
            if a.get("iscrowd", 0):
                ignore |= decode(a["segmentation"])
        name = im.get("frame", Path(im["file_name"]).stem)
        caption = f"{name}: {len(planes)} planes" + (f", {ignore.mean():.0%} ignored" if ignore.any() else "")
        tiles.append(render_tile(rgb, planes, ignore, width=tile_width, caption=caption))
    rows = []
    for r in range(0, len(tiles), cols):
        row = tiles[r:r + cols]
        th = max(t.shape[0] for t in row)
        row = [np.pad(t, ((0, th - t.shape[0]), (0, 0), (0, 0))) for t in row]
        row += [np.zeros_like(row[0])] * (cols - len(row))
        rows.append(np.concatenate(row, 1))
    return np.concatenate(rows, 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("annotations", type=Path, help="COCO annotation file")
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    ap.add_argument("--images", type=Path, default=None, help="image root (default: the annotation file's folder)")
    ap.add_argument("--count", type=int, default=8, help="frames, evenly spaced over the file (default 8)")
    ap.add_argument("--cols", type=int, default=4, help="tiles per row (default 4)")
    ap.add_argument("--tile-width", type=int, default=320, help="tile width in pixels (default 320)")
    ap.add_argument("--frames", type=lambda s: [int(x) for x in s.split(",")], default=None,
                    help="image ids to show instead, comma-separated")
    ap.add_argument("--colours", type=int, default=0, metavar="N",
                    help="store as an N-colour palette PNG (smaller files for docs/; 0 = full colour)")
    args = ap.parse_args(argv)
    sheet = contact_sheet(args.annotations, images=args.images, count=args.count, cols=args.cols,
                          tile_width=args.tile_width, frames=args.frames)
    if args.colours:
        from PIL import Image

        from planesegnet.utils.io import atomic_path

        with atomic_path(args.out) as tmp:
            Image.fromarray(sheet).quantize(colors=args.colours, method=Image.Quantize.MEDIANCUT,
                                            dither=Image.Dither.NONE).save(tmp, format="PNG", optimize=True)
    else:
        write_image_atomic(args.out, sheet)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

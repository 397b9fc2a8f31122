"""``planeseg synth``: procedural indoor RGB-D frames with exact plane ground truth."""
from __future__ import annotations

import time

from ..errors import InputError
from ._args import parse_float, parse_int, parse_size

HELP = "Render procedural indoor RGB-D frames with exact plane instance ground truth (generic RGB-D + COCO)."

EXAMPLES = """\
  planeseg synth synth-data --count 100 --seed 0 --size 320x240
      100 frames into synth-data/: rgb/, depth/ (mm), depth_clean/, labels/, intrinsics.json, annotations.json
  planeseg synth /data/synth-train --count 20000 --seed 1 --size 640x480 --workers 8
  planeseg synth synth-train --count 6000 --seed 1000 --min-plane-area 0.01
      only planes on at least 1 % of the image (~10 per frame, like ScanNet's and 2D-3D-S's plane labels)
  planeseg synth synth-val --count 500 --seed 2 --size 320x240 --focal 260
      a validation set: a different seed never repeats frames of another seed
  planeseg label --rgbd synth-val --out synth-val-labelled
      label the synthetic depth with NDT-RANSAC and compare with synth-val/annotations.json
  planeseg synth synth-photo --count 3000 --seed 5000 --photo-textures tum_train_rgb --min-plane-area 0.01
      a fraction of walls, floors, cabinet fronts and table tops textured with crops of real photos
  planeseg synth synth-merged --count 1200 --seed 1000 --merge-coplanar
      a row of cabinet doors touching in the image is one plane, as the depth labeller labels real frames
  planeseg synth synth-handheld --count 1200 --seed 7000 --camera handheld --merge-coplanar
      the views of a hand-held recording: steeper looks down at tables and floors, rolled cameras
  planeseg synth seq --sequence 60 --seed 0 --size 320x240
      one scene along a smooth camera path, TUM layout (rgb.txt, depth.txt, groundtruth.txt) with global plane
      ids in labels/ and world planes in planes.json, for `planeseg slam seq --out seq-slam`
"""


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="DIR", help="output folder (created; files of the same names are replaced)")
    # numbers are parsed in run() so that a bad value gives the one-line error of every other failure
    parser.add_argument("--count", default="100", metavar="N", help="number of frames (default 100)")
    parser.add_argument("--seed", default="0", metavar="S",
                        help="dataset seed, >= 0 (default 0); frame i uses SeedSequence([S, i])")
    parser.add_argument("--size", default="320x240", metavar="WxH", help="image size in pixels (default 320x240)")
    parser.add_argument("--workers", default="1", metavar="N", help="worker processes (default 1)")
    parser.add_argument("--focal", default=None, metavar="PX", help="focal length fx = fy in pixels (default 0.9*W)")
    parser.add_argument("--min-plane-area", default=None, metavar="FRAC",
                        help="planes on less than this fraction of the image get no instance (default 0.0005; "
                             "0.01 matches the real plane datasets of the paper's Table I)")
    parser.add_argument("--sequence", default=None, metavar="N",
                        help="instead of independent frames: N frames of one scene along a smooth camera path, "
                             "TUM layout with exact poses (groundtruth.txt) and frame-to-frame plane ids")
    parser.add_argument("--photo-textures", default=None, metavar="DIR",
                        help="folder of real photos: a fraction of the walls, floors, cabinet fronts and table tops "
                             "get a random crop of one as texture (ground truth unchanged); use only photos whose "
                             "licence allows what you do with the frames")
    parser.add_argument("--photo-fraction", default="0.5", metavar="F",
                        help="with --photo-textures: chance that a surface material gets a photo (default 0.5)")
    parser.add_argument("--merge-coplanar", action="store_true",
                        help="coplanar faces that touch in the image (a row of cabinet doors, drawer fronts) are one "
                             "instance, as `planeseg label` labels real frames (default: one instance per face)")
    parser.add_argument("--camera", default="room", choices=("room", "handheld"),
                        help="camera pitch and roll: room (default: mostly level, pitch -34°..+17°) or handheld "
                             "(a third looking down at tables and floors, pitch to -57°, half the views rolled, "
                             "σ 20°)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    count = parse_int("--count", args.count, 1)
    seed = parse_int("--seed", args.seed, 0)
    workers = parse_int("--workers", args.workers, 1)
    width, height = parse_size(args.size)
    focal = None if args.focal is None else parse_float("--focal", args.focal, ok=lambda v: v > 0,
                                                         requirement="must be a positive number of pixels")
    min_area = None if args.min_plane_area is None else parse_float(
        "--min-plane-area", args.min_plane_area, ok=lambda v: 0.0 <= v < 1.0, requirement="must be in [0, 1)")
    photo_fraction = parse_float("--photo-fraction", args.photo_fraction, ok=lambda v: 0.0 <= v <= 1.0,
                                 requirement="must be in [0, 1]")
    from pathlib import Path

    if args.merge_coplanar and args.sequence is not None:
        raise InputError("--merge-coplanar: not available with --sequence")
    if args.camera != "room" and args.sequence is not None:
        raise InputError("--camera: not available with --sequence (its camera follows a smooth path)")
    photos = None
    if args.photo_textures is not None:
        if args.sequence is not None:
            raise InputError("--photo-textures: not available with --sequence")
        from ..synth.photo import photo_bank

        # a missing or empty folder: InputError naming it; the same cached bank generate_dataset looks up
        photos = photo_bank(str(Path(args.photo_textures).resolve()))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if args.sequence is not None:
        n = parse_int("--sequence", args.sequence, 2)
        if width < 32 or height < 24:
            raise InputError(f"--size {width}x{height}: a sequence needs at least 32x24")
        from ..synth.sequence import generate_sequence

        start = time.perf_counter()
        generate_sequence(out, count=n, seed=seed, width=width, height=height, focal_px=focal,
                          progress=not args.quiet)
        print(f"wrote a {n}-frame sequence {width}x{height} to {out}/ (rgb.txt, depth.txt, groundtruth.txt, rgb/, "
              f"depth/, labels/, planes.json) in {time.perf_counter() - start:.1f} s")
        return 0
    from ..synth import generate_dataset

    start = time.perf_counter()
    generate_dataset(out, count=count, seed=seed, width=width, height=height, workers=workers,
                     progress=not args.quiet, focal_px=focal, min_plane_area=min_area,
                     photo_textures=None if photos is None else photos.folder, photo_fraction=photo_fraction,
                     merge_coplanar=args.merge_coplanar, camera_poses=args.camera)
    seconds = time.perf_counter() - start
    textured = "" if photos is None else f", photo textures from {len(photos)} photos in {photos.folder}"
    print(f"wrote {count} frames {width}x{height} to {out}/ (annotations.json, rgb/, depth/, depth_clean/, labels/) "
          f"in {seconds:.1f} s{textured}")
    return 0

"""Commands that chain with no extra flag: `planeseg label --out L`, then `planeseg eval --annotations
L/annotations.json` and `planeseg train train.data=L/annotations.json train.val_data=...` (no --images, no
train.images / train.val_images: the image root defaults to the annotation file's folder, and the labeller writes
file_name relative to its OUT folder), each in its own subprocess, on a tiny generic RGB-D folder."""
import json

from conftest import planeseg
from toy_planes import TINY_MODEL

from planesegnet.api import PlaneSegNet


def test_label_then_eval_needs_no_images_flag(tmp_path):
    rgbd = tmp_path / "rgbd"  # generic layout: rgb/, depth/, intrinsics.json (synthetic rooms, 160x120)
    planeseg("synth", rgbd, "--count", "2", "--seed", "5", "--size", "160x120", "--quiet")
    labels = tmp_path / "labels"  # a sibling of the RGB-D folder: file_name entries climb out of it ("../rgbd/...")
    planeseg("label", "--rgbd", rgbd, "--out", labels, "--format", "generic", "--quiet")
    coco = json.loads((labels / "annotations.json").read_text())
    assert [im["file_name"] for im in coco["images"]] == ["../rgbd/rgb/000000.png", "../rgbd/rgb/000001.png"]
    assert len(coco["annotations"]) >= 2  # the labeller found planes: the evaluation below has ground truth

    proc = planeseg("eval", "--annotations", labels / "annotations.json", "--json")
    report = json.loads(proc.stdout)
    assert report["images"] == 2 and report["failed_images"] == []
    for key in ("box_AP50", "mask_AP50", "box_AP", "mask_AP"):
        assert 0.0 <= report[key] <= 100.0, (key, report[key])
    assert set(report["VOI"]) == {"all_pixels", "gt_planar"} and report["fps"] > 0
    # the bundled model finds some of the labeller's planes on these rooms (a wrong image root is a missing-file
    # error above)
    assert report["mask_AP50"] > 0.0

    # training and its validation read the same file the same way
    ann = labels / "annotations.json"
    planeseg("train", "planesegnet_lite", "model.backbone.pretrained=null", *TINY_MODEL, f"train.data={ann}",
             f"train.val_data={ann}", f"train.out={tmp_path / 'run'}", "train.batch_size=2", "train.epochs=1",
             "train.val_every=1", "train.workers=0", "--no-progress")
    validation = PlaneSegNet.from_pretrained(tmp_path / "run" / "model.safetensors").metadata["validation"]
    assert validation["val_images"] == 2  # both images found through the default root

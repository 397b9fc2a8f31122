"""The Python API: from_pretrained / predict / save, on a tiny lite model."""
import numpy as np
import pytest
import torch

from planesegnet import Planes, PlaneSegNet
from planesegnet.errors import InputError, ModelFileError

# conf_threshold 0: a random model's scores are low, and these tests need candidates to post-process
TINY = ["model.backbone.pretrained=null", "model.input.width=128", "model.input.height=96",
        "model.post.conf_threshold=0.0"]


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return PlaneSegNet.from_pretrained("planesegnet_lite", overrides=TINY)


def test_predict_returns_planes_at_image_size(tiny_model):
    rgb = np.random.default_rng(0).integers(0, 255, (75, 130, 3), dtype=np.uint8)
    planes = tiny_model.predict(rgb, score_threshold=0.0)
    assert isinstance(planes, Planes)
    assert planes.masks.shape[1:] == (75, 130) and planes.masks.dtype == torch.bool
    assert planes.boxes.shape == (len(planes), 4)
    assert (planes.boxes[:, 0::2] <= 130).all() and (planes.boxes[:, 1::2] <= 75).all()
    assert torch.all(planes.scores[:-1] >= planes.scores[1:])  # sorted by score
    assert len(planes) <= tiny_model.cfg.post.max_detections
    lm = planes.to_label_map()
    assert lm.shape == (75, 130) and lm.dtype == np.uint16
    # a higher threshold never gives more planes
    assert len(tiny_model.predict(rgb, score_threshold=0.5)) <= len(planes)


def test_grayscale_rgba_and_16bit_inputs(tiny_model):
    g = np.random.default_rng(1).integers(0, 255, (60, 80), dtype=np.uint8)
    a = tiny_model.predict(g, score_threshold=0.0)
    b = tiny_model.predict(np.repeat(g[..., None], 3, 2), score_threshold=0.0)
    assert torch.equal(a.masks, b.masks)
    rgba = np.concatenate([np.repeat(g[..., None], 3, 2), np.full((60, 80, 1), 255, np.uint8)], 2)
    assert torch.equal(tiny_model.predict(rgba, score_threshold=0.0).masks, a.masks)
    assert tiny_model.predict(g.astype(np.uint16) * 257, score_threshold=0.0).masks.shape == (len(a), 60, 80)
    with pytest.raises(InputError):
        tiny_model.predict(np.zeros((1, 1, 3), np.uint8))


def test_masks_follow_the_image_under_letterboxing(tiny_model):
    # a 2x nearest-upsampled copy letterboxes (area resize) to exactly the same network input as the original,
    # so its planes must be the same planes at twice the size
    rgb = np.random.default_rng(2).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    big = np.repeat(np.repeat(rgb, 2, 0), 2, 1)
    small = tiny_model.predict(rgb, score_threshold=0.0)
    large = tiny_model.predict(big, score_threshold=0.0)
    assert len(large) == len(small) > 0
    assert torch.allclose(large.boxes, small.boxes * 2, atol=1e-3)
    # masks: sample the large ones at the small pixel centres (2x+0.5 -> pixel 2x or 2x+1 straddle; use 2x+1)
    agree = (large.masks[:, 1::2, 1::2] == small.masks).float().mean()
    assert agree > 0.99


def test_save_and_reload_model_file(tmp_path, tiny_model):
    path = tiny_model.save(tmp_path / "m.safetensors")
    again = PlaneSegNet.from_pretrained(path)
    assert again.cfg == tiny_model.cfg and again.trained is False
    rgb = np.random.default_rng(3).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    a, b = tiny_model.predict(rgb, score_threshold=0.0), again.predict(rgb, score_threshold=0.0)
    assert torch.equal(a.masks, b.masks) and torch.allclose(a.scores, b.scores)


def test_bad_model_files_raise_naming_the_file(tmp_path, tiny_model):
    import pickle

    pkl = tmp_path / "evil.pt"
    pkl.write_bytes(pickle.dumps({"a": 1}))
    txt = tmp_path / "notes.safetensors"
    txt.write_text("hello, I am not a model")
    empty = tmp_path / "empty.safetensors"
    empty.write_bytes(b"")
    torch.save({"w": torch.zeros(2)}, tmp_path / "torch.pth")
    for p in (pkl, txt, empty, tmp_path / "torch.pth", tmp_path / "missing.safetensors"):
        with pytest.raises(ModelFileError, match=p.name):
            PlaneSegNet.from_pretrained(p)
    # a safetensors file without our config
    from safetensors.torch import save_file
    save_file({"w": torch.zeros(2)}, str(tmp_path / "plain.safetensors"))
    with pytest.raises(ModelFileError, match="plain.safetensors"):
        PlaneSegNet.from_pretrained(tmp_path / "plain.safetensors")

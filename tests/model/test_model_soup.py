"""bench/model_soup.py: the average of two model files is their weights' mean, under the first file's config, and
files of another network are refused naming the file."""
import sys
from pathlib import Path

import pytest
import torch

from planesegnet.config import load_config
from planesegnet.errors import ModelFileError
from planesegnet.model.checkpoint import read_model_file, save_model_file
from planesegnet.model.network import build_model

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import model_soup  # noqa: E402


def _file(path, seed, *overrides):
    cfg = load_config("planesegnet_lite", ["model.backbone.pretrained=null", *overrides]).model
    torch.manual_seed(seed)
    return save_model_file(path, build_model(cfg).state_dict(), cfg)


def test_soup_is_the_mean_of_the_weights(tmp_path):
    a, b = _file(tmp_path / "a.safetensors", 0), _file(tmp_path / "b.safetensors", 1)
    out = tmp_path / "soup.safetensors"
    assert model_soup.main([str(out), str(a), str(b)]) == 0
    cfg, state, meta = read_model_file(out)
    _, sa, _ = read_model_file(a)
    _, sb, _ = read_model_file(b)
    assert cfg == read_model_file(a)[0] and meta["soup_of"] == [str(a), str(b)]
    differ = [k for k in sa if not torch.equal(sa[k], sb[k])]
    assert differ  # two seeds: the soup is not one of its ingredients
    for k in sa:
        if sa[k].is_floating_point():
            assert torch.allclose(state[k], (sa[k] + sb[k]) / 2, rtol=1e-6, atol=1e-7), k
        else:  # counters (BatchNorm's num_batches_tracked): equal in both, kept
            assert torch.equal(state[k], sa[k]), k


def test_soup_refuses_another_network_naming_the_file(tmp_path, capsys):
    a = _file(tmp_path / "a.safetensors", 0)
    other = _file(tmp_path / "other.safetensors", 0, "model.protonet.skip_c2=true")
    with pytest.raises(ModelFileError, match="other.safetensors: its configuration differs"):
        model_soup.soup([a, other])
    assert model_soup.main([str(tmp_path / "x.safetensors"), str(a), str(other)]) == 1
    assert "other.safetensors" in capsys.readouterr().err and not (tmp_path / "x.safetensors").exists()

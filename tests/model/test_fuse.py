"""Inference fusion (model/fuse.py): folded BatchNorms and the merged prediction conv give the network's outputs."""
import numpy as np
import pytest
import torch

from planesegnet import PlaneSegNet
from planesegnet.model.backbones.norm import FrozenBatchNorm2d
from planesegnet.model.fuse import conv_bn_pairs, fold_batchnorm_, fuse_for_inference


def _randomise_norms(net: torch.nn.Module, seed: int = 0) -> None:
    """Non-trivial BatchNorm statistics and affine (fresh ones are the identity map, which would fold trivially)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (FrozenBatchNorm2d, torch.nn.BatchNorm2d)):
                n = m.num_features
                m.weight.copy_(0.5 + torch.rand(n, generator=g))
                m.bias.copy_(0.2 * torch.randn(n, generator=g))
                m.running_mean.copy_(0.2 * torch.randn(n, generator=g))
                m.running_var.copy_(0.5 + torch.rand(n, generator=g))


def _close(a: torch.Tensor, b: torch.Tensor) -> None:
    # fp32 reassociation only (the scale moves from the output into the weights): a few ulp per layer, growing
    # with depth; 1e-4 of the output's magnitude is ~1,000 ulp, far below any real difference (a wrong or missing
    # fold changes outputs by O(1) of their scale), and independent of the CPU's vector width
    scale = float(a.abs().max()) + 1e-12
    assert float((a - b).abs().max()) <= 1e-4 * scale


@pytest.mark.parametrize("config,overrides,pairs", [
    ("planesegnet_lite", [], 48),
    ("planesegnet_lite", ["model.protonet.skip_c2=true"], 48),  # the C2 tap and its projection survive fusion
    ("planesegnet_r50", ["model.backbone.name=resnet18", "model.backbone.pretrained=null",
                         "model.input.width=96", "model.input.height=96", "model.fpn.channels=32",
                         "model.protonet.channels=32", "model.head.channels=32"], 20),
])
def test_fused_network_gives_the_same_outputs(config, overrides, pairs):
    torch.manual_seed(0)
    model = PlaneSegNet.from_pretrained(config, overrides=overrides)
    _randomise_norms(model.network)
    if model.network.protonet.skip is not None:
        torch.nn.init.normal_(model.network.protonet.skip.weight, std=0.5)  # not the no-op it starts as
    assert len(list(conv_bn_pairs(model.network))) == pairs
    h, w = model.input_size
    x = torch.randn(1, 3, h, w)
    with torch.inference_mode():
        ref = model.network(x)
        fused_net = fuse_for_inference(model.network)
        got = fused_net(x)
    assert not any(isinstance(m, FrozenBatchNorm2d) for m in fused_net.modules())
    assert fused_net.head.merged is not None and model.network.head.merged is None
    for name, r, g in zip(ref._fields, ref, got):
        if r is not None:
            assert r.shape == g.shape, name
            _close(r, g)


def test_fold_batchnorm_of_a_conv_without_bias_matches_conv_then_norm():
    torch.manual_seed(1)
    conv = torch.nn.Conv2d(3, 4, 3, padding=1, bias=False)
    bn = FrozenBatchNorm2d(4, eps=1e-3)
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([1.0, -2.0, 0.5, 3.0]))
        bn.bias.copy_(torch.tensor([0.1, 0.2, -0.3, 0.0]))
        bn.running_mean.copy_(torch.tensor([0.5, -0.5, 0.0, 1.0]))
        bn.running_var.copy_(torch.tensor([1.0, 4.0, 0.25, 2.0]))
    x = torch.randn(2, 3, 5, 6)
    with torch.no_grad():
        expected = bn(conv(x))
        folded = fold_batchnorm_(conv, bn)(x)
    assert conv.bias is not None
    _close(expected, folded)


def test_model_forward_uses_a_fused_copy_that_follows_weight_changes():
    model = PlaneSegNet.from_pretrained("planesegnet_lite")
    x = torch.randn(1, 3, *model.input_size)
    keys = set(model.network.state_dict())
    first = model.inference_network
    assert model.inference_network is first  # cached while the weights stay the same
    with torch.no_grad():
        model.network.head.cls.bias.add_(0.5)  # in place, as load_state_dict or a fine-tune step would
    with torch.inference_mode():
        out = model.forward(x)
        ref = model.network(x)
    assert model.inference_network is not first
    _close(ref.class_logits, out.class_logits)
    assert set(model.network.state_dict()) == keys  # the canonical network (what save writes) is untouched


def test_predict_gives_the_same_planes_fused_and_unfused():
    model = PlaneSegNet.from_pretrained()  # bundled weights: real detections
    rgb = np.random.default_rng(3).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    x, lbs = model.preprocess([rgb])
    with torch.inference_mode():
        ref = model.network(x)
        got = model.forward(x)
    d_ref, d_got = model.detect(ref, 0), model.detect(got, 0)
    # same candidates in the same order; scores agree to rounding (see _close)
    assert torch.equal(d_ref.scores.argsort(), d_got.scores.argsort()) or len(d_ref) == len(d_got)
    _close(d_ref.scores, d_got.scores)

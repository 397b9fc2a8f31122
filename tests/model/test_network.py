"""Shapes of every stage, anchors, FPN/RFA behaviour, and model files."""
import pytest
import torch

from planesegnet.config import load_config, replace
from planesegnet.model.anchors import anchor_shapes, generate_anchors
from planesegnet.model.fpn import FPN, ResidualFeatureAugmentation, adaptive_avg_pool2d_matmul
from planesegnet.model.network import build_model


def _expected(cfg, h, w):
    sizes = []
    for _ in range(3):
        h, w = -(-h // 2), -(-w // 2)
    for _ in range(5):
        sizes.append((h, w))
        h, w = -(-h // 2), -(-w // 2)
    return sizes


@pytest.mark.parametrize("name,size", [("planesegnet_r101", (550, 550)), ("planesegnet_r101", (480, 640)),
                                       ("planesegnet_lite", (240, 320))])
def test_stage_shapes(name, size):
    cfg = load_config(name).model
    cfg = replace(cfg, **{"input.height": size[0], "input.width": size[1], "backbone.pretrained": None})
    torch.manual_seed(0)
    net = build_model(cfg).eval()
    x = torch.randn(1, 3, *size)
    with torch.no_grad():
        c3, c4, c5 = net.backbone(x)
        pyramid = net.fpn(c3, c4, c5)
        out = net(x)
    levels = _expected(cfg, *size)
    assert [tuple(p.shape[-2:]) for p in pyramid] == levels
    assert all(p.shape[1] == cfg.fpn.channels for p in pyramid)
    assert (c3.shape[1], c4.shape[1], c5.shape[1]) == tuple(net.backbone.out_channels)
    k = cfg.protonet.num_prototypes
    per_loc = cfg.head.scales_per_octave * len(cfg.head.aspect_ratios)
    a = sum(h * w for h, w in levels) * per_loc
    assert out.box_deltas.shape == (1, a, 4)
    assert out.class_logits.shape == (1, a, 2)
    assert out.coefficients.shape == (1, a, k) and out.coefficients.abs().max() <= 1
    stride = 4 if cfg.protonet.upsample else 8
    assert out.prototypes.shape == (1, levels[0][0] * (8 // stride), levels[0][1] * (8 // stride), k)
    assert (out.prototypes >= 0).all()
    assert net.anchors(*size).shape == (a, 4)
    assert net.feature_sizes(*size) == levels
    assert out.semantic_logits is None  # eval mode
    if name == "planesegnet_r101" and size == (550, 550):
        # YOLACT at 550: (69² + 35² + 18² + 9² + 5²) locations, P3 at 69 -> prototypes 138 × 138
        assert a == 6416 * 9 and out.prototypes.shape[1:3] == (138, 138)


def test_training_mode_adds_semantic_logits():
    cfg = replace(load_config("planesegnet_lite").model, **{"backbone.pretrained": None})
    net = build_model(cfg).train()
    out = net(torch.randn(2, 3, 96, 128))
    assert out.semantic_logits.shape == (2, 1, 12, 16)


def test_yolact_anchor_layout():
    # YOLACT++ at 550: P3 size 24, scales 24·2^(j/3), aspect ratios 1, 1/2, 2 (w = s·sqrt(a))
    shapes = anchor_shapes(size=24, scales_per_octave=3, aspect_ratios=(1, 0.5, 2))
    assert len(shapes) == 9
    assert shapes[0] == pytest.approx((24.0, 24.0))
    assert shapes[1] == pytest.approx((24 * 0.5 ** 0.5, 24 / 0.5 ** 0.5))
    assert shapes[3] == pytest.approx((24 * 2 ** (1 / 3), 24 * 2 ** (1 / 3)))
    a = generate_anchors([(2, 3)], image_size=(16, 24), sizes=(8,), scales_per_octave=1, aspect_ratios=(1.0,),
                         reference=16)
    # row-major cells of 8 px, centres at 4, 12, 20 / 4, 12
    assert a.tolist() == [[4, 4, 8, 8], [12, 4, 8, 8], [20, 4, 8, 8], [4, 12, 8, 8], [12, 12, 8, 8], [20, 12, 8, 8]]


@pytest.mark.numeric  # float32 in two kernel paths; rerun with kernels capped to AVX2
def test_adaptive_pool_matmul_equals_torch():
    x = torch.randn(2, 3, 17, 23)
    # Both are float32 means over windows of at most H·W = 391 values, summed in different orders (two small MKL
    # matmuls vs ATen's pooling kernel, AVX2 or AVX-512): a sum of n terms in any order is within n·u·Σ|x| of the
    # exact one (u = eps / 2), so the two means differ by at most n·eps·max|x| (~2e-4 here; measured 1e-7). A wrong
    # window boundary is off by O(0.1).
    atol = 17 * 23 * torch.finfo(torch.float32).eps * float(x.abs().max())
    for size in [(1, 1), (2, 2), (5, 7), (17, 23)]:
        assert torch.allclose(adaptive_avg_pool2d_matmul(x, size), torch.nn.functional.adaptive_avg_pool2d(x, size),
                              rtol=0, atol=atol)


def test_rfa_is_added_to_c5_lateral_and_switchable():
    torch.manual_seed(0)
    c3, c4, c5 = torch.randn(1, 8, 16, 16), torch.randn(1, 16, 8, 8), torch.randn(1, 32, 4, 4)
    with_rfa = FPN((8, 16, 32), 12, rfa=True)
    without = FPN((8, 16, 32), 12, rfa=False)
    without.load_state_dict({k: v for k, v in with_rfa.state_dict().items() if not k.startswith("rfa.")})
    a, b = with_rfa(c3, c4, c5), without(c3, c4, c5)
    assert not torch.allclose(a[2], b[2])
    # zeroing the residual makes both identical
    rfa = with_rfa.rfa
    with torch.no_grad():
        for conv in rfa.context_convs:
            conv.weight.zero_(); conv.bias.zero_()
    assert all(torch.allclose(p, q) for p, q in zip(with_rfa(c3, c4, c5), b))
    assert isinstance(rfa, ResidualFeatureAugmentation) and rfa.fusion[0].out_channels == 6  # hidden halved
    assert len(rfa.context_convs) == 3 and rfa.ratios == (0.1, 0.2, 0.3)


def _lite(*overrides):
    cfg = load_config("planesegnet_lite", ["model.backbone.pretrained=null", *overrides]).model
    torch.manual_seed(0)
    return build_model(cfg).eval()


def test_protonet_c2_skip_starts_at_zero_then_changes_only_the_prototypes():
    plain, skip = _lite(), _lite("model.protonet.skip_c2=true")
    missing, unexpected = skip.load_state_dict(plain.state_dict(), strict=False)
    assert sorted(missing) == ["protonet.skip.bias", "protonet.skip.weight"] and not unexpected
    assert skip.protonet.skip.in_channels == skip.backbone.c2_channels == 24
    x = torch.randn(1, 3, 96, 128)
    with torch.no_grad():
        a, b = plain(x), skip(x)
        # a model trained without the skip gives exactly its old outputs: the projection starts at zero
        assert all(torch.equal(u, v) for u, v in zip(a[:4], b[:4]))
        torch.nn.init.normal_(skip.protonet.skip.weight, std=0.5)
        c = skip(x)
    for name in ("box_deltas", "class_logits", "coefficients"):
        assert torch.equal(getattr(a, name), getattr(c, name)), name
    assert (c.prototypes - a.prototypes).abs().max() > 1e-3  # the stride-4 features reach the prototypes
    # ... and they are trained: a loss on the prototypes has a gradient on the zero-initialised projection
    fresh = _lite("model.protonet.skip_c2=true").train()
    fresh(x).prototypes.sum().backward()
    assert fresh.protonet.skip.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("height,width", [(100, 130), (96, 128)])
def test_protonet_c2_skip_pads_when_stride_4_is_a_row_short(height, width):
    # 100 -> C2 25 rows but P3 13 rows, upsampled to 26: the projected C2 is padded, the prototype grid stays 2·P3
    net = _lite("model.protonet.skip_c2=true")
    torch.nn.init.normal_(net.protonet.skip.weight, std=0.5)
    with torch.no_grad():
        out = net(torch.randn(1, 3, height, width))
    p3 = net.feature_sizes(height, width)[0]
    assert out.prototypes.shape[1:3] == (2 * p3[0], 2 * p3[1])


def test_protonet_c2_skip_needs_upsampling_and_c2():
    with pytest.raises(ValueError, match="skip_c2 needs protonet.upsample"):
        _lite("model.protonet.skip_c2=true", "model.protonet.upsample=false")
    net = _lite("model.protonet.skip_c2=true")
    with pytest.raises(ValueError, match="pass the backbone's C2"):
        net.protonet(torch.randn(1, 96, 12, 16))

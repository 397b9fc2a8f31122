"""Backbones: shapes, torchvision key compatibility, checkpoint loading, EfficientNet-Lite0 ImageNet weights,
deformable stages, frozen BatchNorm, build_backbone errors."""
from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from planesegnet.config import BackboneConfig
from planesegnet.errors import ModelFileError
from planesegnet.model.backbones import (BACKBONE_NAMES, EfficientNetLite0, FrozenBatchNorm2d,
                                         ModulatedDeformConv2d, build_backbone, freeze_batchnorm,
                                         lite0_weights_path, load_efficientnet_lite0, load_torchvision_resnet,
                                         resnet)

# Parameters (not buffers) of torchvision's resnet18, name and shape, in state-dict order, written out by hand
# from torchvision/models/resnet.py; every BatchNorm also has running_mean, running_var, num_batches_tracked.
TORCHVISION_RESNET18_PARAMS = """
conv1.weight 64,3,7,7
bn1.weight 64
bn1.bias 64
layer1.0.conv1.weight 64,64,3,3
layer1.0.bn1.weight 64
layer1.0.bn1.bias 64
layer1.0.conv2.weight 64,64,3,3
layer1.0.bn2.weight 64
layer1.0.bn2.bias 64
layer1.1.conv1.weight 64,64,3,3
layer1.1.bn1.weight 64
layer1.1.bn1.bias 64
layer1.1.conv2.weight 64,64,3,3
layer1.1.bn2.weight 64
layer1.1.bn2.bias 64
layer2.0.conv1.weight 128,64,3,3
layer2.0.bn1.weight 128
layer2.0.bn1.bias 128
layer2.0.conv2.weight 128,128,3,3
layer2.0.bn2.weight 128
layer2.0.bn2.bias 128
layer2.0.downsample.0.weight 128,64,1,1
layer2.0.downsample.1.weight 128
layer2.0.downsample.1.bias 128
layer2.1.conv1.weight 128,128,3,3
layer2.1.bn1.weight 128
layer2.1.bn1.bias 128
layer2.1.conv2.weight 128,128,3,3
layer2.1.bn2.weight 128
layer2.1.bn2.bias 128
layer3.0.conv1.weight 256,128,3,3
layer3.0.bn1.weight 256
layer3.0.bn1.bias 256
layer3.0.conv2.weight 256,256,3,3
layer3.0.bn2.weight 256
layer3.0.bn2.bias 256
layer3.0.downsample.0.weight 256,128,1,1
layer3.0.downsample.1.weight 256
layer3.0.downsample.1.bias 256
layer3.1.conv1.weight 256,256,3,3
layer3.1.bn1.weight 256
layer3.1.bn1.bias 256
layer3.1.conv2.weight 256,256,3,3
layer3.1.bn2.weight 256
layer3.1.bn2.bias 256
layer4.0.conv1.weight 512,256,3,3
layer4.0.bn1.weight 512
layer4.0.bn1.bias 512
layer4.0.conv2.weight 512,512,3,3
layer4.0.bn2.weight 512
layer4.0.bn2.bias 512
layer4.0.downsample.0.weight 512,256,1,1
layer4.0.downsample.1.weight 512
layer4.0.downsample.1.bias 512
layer4.1.conv1.weight 512,512,3,3
layer4.1.bn1.weight 512
layer4.1.bn1.bias 512
layer4.1.conv2.weight 512,512,3,3
layer4.1.bn2.weight 512
layer4.1.bn2.bias 512
fc.weight 1000,512
fc.bias 1000
"""

# torchvision's published parameter counts (classifier included).
TORCHVISION_PARAM_COUNTS = {"resnet18": 11_689_512, "resnet34": 21_797_672, "resnet50": 25_557_032,
                            "resnet101": 44_549_160}
EXPECTED_CHANNELS = {"resnet18": (128, 256, 512), "resnet34": (128, 256, 512), "resnet50": (512, 1024, 2048),
                     "resnet101": (512, 1024, 2048), "efficientnet_lite0": (40, 112, 320)}


def _torchvision_resnet18_state() -> "collections.OrderedDict[str, torch.Tensor]":
    """A state dict with exactly torchvision resnet18's keys and shapes, random values."""
    gen = torch.Generator().manual_seed(0)
    state = collections.OrderedDict()
    for line in TORCHVISION_RESNET18_PARAMS.strip().splitlines():
        name, shape = line.split()
        dims = tuple(int(d) for d in shape.split(","))
        state[name] = torch.randn(dims, generator=gen)
        if name.endswith(".bias") and not name.startswith("fc."):  # convs have no bias: this is a BatchNorm
            prefix = name[:-len("bias")]
            state[prefix + "running_mean"] = torch.randn(dims, generator=gen)
            state[prefix + "running_var"] = torch.rand(dims, generator=gen) + 0.5
            state[prefix + "num_batches_tracked"] = torch.tensor(7)
    return state


def _conv_size(n: int, kernel: int, stride: int, padding: int) -> int:
    return (n + 2 * padding - kernel) // stride + 1


def _resnet_sizes(n: int) -> tuple[int, int, int]:
    n = _conv_size(n, 7, 2, 3)  # conv1
    n = _conv_size(n, 3, 2, 1)  # maxpool
    c3 = _conv_size(n, 3, 2, 1)
    c4 = _conv_size(c3, 3, 2, 1)
    return c3, c4, _conv_size(c4, 3, 2, 1)


def _lite0_sizes(n: int) -> tuple[int, int, int]:
    n = _conv_size(n, 3, 2, 1)  # stem
    n = _conv_size(n, 3, 2, 1)  # block 1
    c3 = _conv_size(n, 5, 2, 2)  # block 3
    c4 = _conv_size(c3, 3, 2, 1)  # block 5
    return c3, c4, _conv_size(c4, 5, 2, 2)  # block 11


def test_expected_size_formulas_match_the_contract():
    assert _resnet_sizes(550) == (69, 35, 18)
    assert _resnet_sizes(240)[2] == 8 and _resnet_sizes(320)[2] == 10
    assert _lite0_sizes(240) == (30, 15, 8)


# ---------------------------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name", BACKBONE_NAMES)
@pytest.mark.parametrize("height,width", [(64, 64), (96, 128)])
def test_output_shapes_and_channels(name, height, width):
    torch.manual_seed(0)
    backbone = build_backbone(BackboneConfig(name=name, frozen_bn=False)).eval()
    assert backbone.out_channels == EXPECTED_CHANNELS[name]
    x = torch.randn(2, 3, height, width)
    with torch.no_grad():
        features = backbone(x)
    assert isinstance(features, tuple) and len(features) == 3
    sizes = _lite0_sizes if name == "efficientnet_lite0" else _resnet_sizes
    for feature, channels, h, w in zip(features, backbone.out_channels, sizes(height), sizes(width)):
        assert feature.shape == (2, channels, h, w)
        assert torch.isfinite(feature).all()
    # the stride-4 tap for ProtoNet's skip: C2 in front, C3..C5 the very tensors of forward
    with torch.no_grad():
        c2, *rest = backbone.forward_with_c2(x)
    assert c2.shape == (2, backbone.c2_channels, -(-height // 4), -(-width // 4))
    assert all(torch.equal(a, b) for a, b in zip(rest, features)) and len(rest) == 3


@pytest.mark.numeric  # float32 in two kernel paths; rerun with kernels capped to AVX2
def test_channels_last_input_gives_the_same_features():
    torch.manual_seed(0)
    backbone = build_backbone(BackboneConfig(name="resnet18", dcn_stages=(4, 5), dcn_interval=1)).eval()
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        plain = backbone(x)
        channels_last = backbone.to(memory_format=torch.channels_last)(x.contiguous(
            memory_format=torch.channels_last))
    # Two float32 evaluations (oneDNN's blocked vs channels-last kernels; AVX2 or AVX-512) round each conv's sums
    # of up to K = 9·512 products in their own order: ~sqrt(K)·2^-24 ~ 4e-6 relative per conv, compounding over
    # ResNet-18's 20 convs to ~1e-5 of the feature scale (features reach ~10). 1e-4 (abs and rel) is 10x that;
    # measured: at most 6 % of this tolerance used, with and without the AVX2 cap. A wrong layout is off by O(1).
    for a, b in zip(plain, channels_last):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


# ---------------------------------------------------------------------------------------------- torchvision
def test_resnet18_has_torchvision_keys_and_shapes():
    model = resnet("resnet18")
    expected = {k: tuple(v.shape) for k, v in _torchvision_resnet18_state().items()}
    assert len(expected) == 122
    del expected["fc.weight"], expected["fc.bias"]
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert got == expected
    assert list(got) == list(expected)  # same order as torchvision, too


@pytest.mark.parametrize("name", list(TORCHVISION_PARAM_COUNTS))
def test_parameter_counts_match_torchvision(name):
    model = resnet(name)
    classifier = model.out_channels[2] * 1000 + 1000  # fc: (1000, C5) weight + (1000,) bias
    assert sum(p.numel() for p in model.parameters()) + classifier == TORCHVISION_PARAM_COUNTS[name]


def test_bottleneck_stride_sits_on_the_3x3_conv():
    # torchvision v1.5: the 3×3 conv2 of a down-sampling bottleneck strides, its 1×1 conv1 does not.
    model = resnet("resnet50")
    for layer in (model.layer2, model.layer3, model.layer4):
        assert layer[0].conv1.stride == (1, 1) and layer[0].conv2.stride == (2, 2)
        assert layer[0].downsample[0].stride == (2, 2)
    assert model.layer1[0].conv2.stride == (1, 1)


def test_torchvision_checkpoint_round_trip(tmp_path):
    state = _torchvision_resnet18_state()
    path = tmp_path / "resnet18-torchvision.pth"
    torch.save(state, path)
    model = load_torchvision_resnet(resnet("resnet18"), path)
    loaded = model.state_dict()
    assert set(loaded) == set(state) - {"fc.weight", "fc.bias"}
    for key, value in loaded.items():
        assert torch.equal(value, state[key]), key


def test_old_checkpoint_without_num_batches_tracked_loads_into_frozen_and_dcn_models(tmp_path):
    state = {k: v for k, v in _torchvision_resnet18_state().items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / "old.pth"
    torch.save(state, path)
    model = resnet("resnet18", dcn_stages=(3, 4, 5), dcn_interval=1)
    load_torchvision_resnet(freeze_batchnorm(model), path)
    assert torch.equal(model.layer3[1].conv2.weight, state["layer3.1.conv2.weight"])
    assert isinstance(model.layer3[1].conv2, ModulatedDeformConv2d)
    assert not model.layer3[1].conv2.conv_offset.weight.any()  # the new branch keeps its zero start
    assert torch.equal(model.layer2[0].bn1.running_var, state["layer2.0.bn1.running_var"])


def test_build_backbone_loads_pretrained_path_and_freezes(tmp_path):
    state = _torchvision_resnet18_state()
    path = tmp_path / "r18.pth"
    torch.save(state, path)
    backbone = build_backbone(BackboneConfig(name="resnet18", pretrained=str(path), frozen_bn=True))
    assert isinstance(backbone.bn1, FrozenBatchNorm2d)
    assert torch.equal(backbone.layer4[1].bn2.running_mean, state["layer4.1.bn2.running_mean"])
    assert torch.equal(backbone.conv1.weight, state["conv1.weight"])


class _NotAllowed:  # an arbitrary class: only an unsafe load could rebuild it
    pass


def test_bad_checkpoints_raise_model_file_error_naming_the_file(tmp_path):
    model = resnet("resnet18")
    state = _torchvision_resnet18_state()

    missing = dict(state)
    del missing["layer3.1.bn2.running_var"]
    unexpected = dict(state, **{"layer5.0.conv1.weight": torch.zeros(1)})
    wrong_shape = dict(state, **{"layer1.0.conv1.weight": torch.zeros(64, 64, 1, 1)})
    cases = {"missing.pth": (missing, "layer3.1.bn2.running_var"),
             "unexpected.pth": (unexpected, "layer5.0.conv1.weight"),
             "wrong_shape.pth": (wrong_shape, "layer1.0.conv1.weight"),
             "unsafe.pth": ({"x": _NotAllowed()}, "unsafe"),
             "list.pth": ([1, 2, 3], "state dict")}
    for file_name, (content, expected_word) in cases.items():
        path = tmp_path / file_name
        torch.save(content, path)
        with pytest.raises(ModelFileError, match=expected_word) as info:
            load_torchvision_resnet(model, path)
        assert file_name in str(info.value)

    text = tmp_path / "notes.pth"
    text.write_text("this is not a checkpoint\n")
    with pytest.raises(ModelFileError, match="not a PyTorch checkpoint") as info:
        load_torchvision_resnet(model, text)
    assert "notes.pth" in str(info.value)
    with pytest.raises(ModelFileError, match="no such file"):
        load_torchvision_resnet(model, tmp_path / "absent.pth")
    # resnet50 weights do not fit a resnet18
    with pytest.raises(ModelFileError, match="wrong shapes|unexpected"):
        path = tmp_path / "r50.pth"
        torch.save(resnet("resnet50").state_dict(), path)
        load_torchvision_resnet(model, path)


# ---------------------------------------------------------------------------------------------- deformable
def test_dcn_placement_follows_the_interval_convention():
    model = resnet("resnet101", dcn_stages=(3, 4, 5), dcn_interval=3)
    deformable = {name for name, m in model.named_modules() if isinstance(m, ModulatedDeformConv2d)}
    expected = ({"layer2.0.conv2", "layer2.3.conv2", "layer4.0.conv2"}
                | {f"layer3.{i}.conv2" for i in range(0, 23, 3)})
    assert deformable == expected and len(expected) == 11
    only_c5 = resnet("resnet50", dcn_stages=(5,), dcn_interval=1)
    assert {n for n, m in only_c5.named_modules() if isinstance(m, ModulatedDeformConv2d)} == {
        "layer4.0.conv2", "layer4.1.conv2", "layer4.2.conv2"}
    new_keys = set(model.state_dict()) - set(resnet("resnet101").state_dict())
    assert new_keys == {f"{n}.conv_offset.{p}" for n in expected for p in ("weight", "bias")}


@pytest.mark.numeric  # float32 in two kernel paths; rerun with kernels capped to AVX2
def test_dcn_network_starts_as_the_plain_network():
    # With the same trunk weights and zero-initialised offsets the deformable ResNet computes the same features.
    torch.manual_seed(0)
    plain = resnet("resnet50").eval()
    deformable = resnet("resnet50", dcn_stages=(3, 4, 5), dcn_interval=3).eval()
    deformable.load_state_dict(plain.state_dict(), strict=False)
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        # conv2d vs grid_sample + matmul for the deformable layers (exact samples at zero offset): only the
        # summation order differs, ~1e-5 relative after ResNet-50's depth as above (features reach ~50); measured:
        # at most 28 % of this tolerance used, with and without the AVX2 cap
        for a, b in zip(plain(x), deformable(x)):
            torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_bad_dcn_settings_raise():
    with pytest.raises(ValueError, match="among"):
        build_backbone(BackboneConfig(name="resnet50", dcn_stages=(2, 3)))
    with pytest.raises(ValueError, match="dcn_interval"):
        build_backbone(BackboneConfig(name="resnet50", dcn_stages=(3,), dcn_interval=0))
    with pytest.raises(ValueError, match="only available for the ResNet"):
        build_backbone(BackboneConfig(name="efficientnet_lite0", dcn_stages=(5,)))


# ---------------------------------------------------------------------------------------------- frozen BN
@pytest.mark.numeric  # float32 in two kernel paths; rerun with kernels capped to AVX2
def test_frozen_batchnorm_is_frozen():
    torch.manual_seed(0)
    bn = nn.BatchNorm2d(8, eps=1e-3)
    with torch.no_grad():
        bn.running_mean.normal_()
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.normal_()
        bn.bias.normal_()
    frozen = FrozenBatchNorm2d.from_batchnorm(bn)
    assert frozen.eps == 1e-3 and list(frozen.parameters()) == []
    assert set(frozen.state_dict()) == set(bn.state_dict())
    x = torch.randn(4, 8, 5, 6, requires_grad=True)
    frozen.train()
    out_train = frozen(x)
    frozen.eval()
    out_eval = frozen(x)
    torch.testing.assert_close(out_train, out_eval)
    # x·scale + shift vs (x − mean)/sqrt(var + eps)·w + b: a few float32 roundings per element (a few ulp, FMA or
    # not), inside assert_close's float32 default (rtol 1.3e-6, ~11 ulp; atol 1e-5)
    torch.testing.assert_close(out_eval, bn.eval()(x))
    out_train.sum().backward()
    assert x.grad is not None  # gradients flow through to the input ...
    assert all(not b.requires_grad and b.grad is None for b in frozen.buffers())  # ... but not into the BN
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    frozen.train()(torch.randn(4, 8, 5, 6) * 10 + 3)  # a training forward must not update statistics
    assert all(torch.equal(before[k], v) for k, v in frozen.state_dict().items())


def test_frozen_backbone_has_no_batchnorm_and_same_output_in_train_mode():
    torch.manual_seed(0)
    backbone = build_backbone(BackboneConfig(name="efficientnet_lite0", frozen_bn=True))
    assert not any(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())
    assert all(m.eps == 1e-3 for m in backbone.modules() if isinstance(m, FrozenBatchNorm2d))
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        train_out = backbone.train()(x)
        eval_out = backbone.eval()(x)
    for a, b in zip(train_out, eval_out):
        torch.testing.assert_close(a, b)
    trainable = build_backbone(BackboneConfig(name="resnet18", frozen_bn=False))
    frozen = build_backbone(BackboneConfig(name="resnet18", frozen_bn=True))
    bn_params = 2 * sum(m.num_features for m in trainable.modules() if isinstance(m, nn.BatchNorm2d))
    assert (sum(p.numel() for p in trainable.parameters()) - sum(p.numel() for p in frozen.parameters())
            == bn_params)


# ---------------------------------------------------------------------------------------------- Lite0
@pytest.fixture(scope="module")
def lite0_imagenet() -> EfficientNetLite0:
    return load_efficientnet_lite0(EfficientNetLite0(with_classifier=True)).eval()


def test_lite0_packaged_weights_load_strictly(lite0_imagenet):
    state = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    assert len(state) == 296
    own = lite0_imagenet.state_dict()
    assert set(own) == set(state)  # no missing, no unexpected keys
    assert all(own[k].shape == v.shape and torch.equal(own[k], v) for k, v in state.items())


def test_lite0_pretrained_statistics_and_classifier(lite0_imagenet):
    bns = [m for m in lite0_imagenet.modules() if isinstance(m, nn.BatchNorm2d)]
    assert len(bns) == 49 and all(m.eps == 1e-3 for m in bns)
    # ImageNet statistics, not the defaults (mean 0, var 1)
    assert all(m.running_mean.abs().max() > 1e-3 and (m.running_var - 1).abs().max() > 1e-3 for m in bns)
    with torch.no_grad():
        logits = lite0_imagenet.classify(torch.randn(1, 3, 224, 224, generator=torch.Generator().manual_seed(0)))
    assert logits.shape == (1, 1000) and torch.isfinite(logits).all()
    assert not any(isinstance(m, nn.SiLU) for m in lite0_imagenet.modules())  # Lite: ReLU6, no swish


def test_lite0_build_drops_classifier_and_keeps_the_trunk(lite0_imagenet):
    backbone = build_backbone(BackboneConfig(name="efficientnet_lite0", pretrained="imagenet", frozen_bn=False))
    assert not hasattr(backbone, "_fc") and not hasattr(backbone, "_conv_head")
    assert len(backbone.state_dict()) == 296 - 8  # _conv_head.weight, 5 × _bn1, _fc.weight/bias
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        for a, b in zip(backbone.eval()(x), lite0_imagenet(x)):
            torch.testing.assert_close(a, b)
    with pytest.raises(RuntimeError, match="classifier"):
        backbone.classify(x)


def test_lite0_batchnorm_statistics_fit_a_real_image(lite0_imagenet, real_data):
    # With the right architecture (activation, skips, ImageNet normalisation) the channel means entering each BN
    # lie near its ImageNet running means; swish instead of ReLU6 raises the mean |z| to about 1.
    from PIL import Image

    folder = real_data / "nyu_depth_v2_open3d"
    if not (folder / "NYU_color.ppm").is_file():
        pytest.skip(f"{folder}/NYU_color.ppm is absent")
    rgb = np.asarray(Image.open(folder / "NYU_color.ppm").convert("RGB").resize((320, 240)), dtype=np.float32)
    mean, std = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])
    x = torch.from_numpy(((rgb - mean) / std).astype(np.float32)).permute(2, 0, 1)[None]
    z_scores = []

    def record(module, inputs, _output):
        channel_means = inputs[0].mean(dim=(0, 2, 3))
        z = (channel_means - module.running_mean).abs() / (module.running_var + module.eps).sqrt()
        z_scores.append(z.mean().item())

    hooks = [m.register_forward_hook(record) for m in lite0_imagenet.modules() if isinstance(m, nn.BatchNorm2d)]
    try:
        with torch.no_grad():
            lite0_imagenet.classify(x)
    finally:
        for hook in hooks:
            hook.remove()
    assert len(z_scores) == 49
    assert np.mean(z_scores) < 0.6 and max(z_scores) < 1.0


def test_lite0_bad_weight_file(tmp_path):
    path = tmp_path / "lite.pth"
    state = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    del state["_blocks.7._bn1.running_mean"]
    torch.save(state, path)
    with pytest.raises(ModelFileError, match=r"lite\.pth.*_blocks\.7\._bn1\.running_mean"):
        load_efficientnet_lite0(EfficientNetLite0(with_classifier=True), path)
    with pytest.raises(ModelFileError, match="lite.pth"):
        build_backbone(BackboneConfig(name="efficientnet_lite0", pretrained=str(path)))


# ---------------------------------------------------------------------------------------------- builder
def test_unknown_backbone_name_lists_valid_names():
    with pytest.raises(ValueError) as info:
        build_backbone(BackboneConfig(name="resnet152"))
    message = str(info.value)
    assert "resnet152" in message and all(name in message for name in BACKBONE_NAMES)


def test_imagenet_for_resnet_is_a_clear_error():
    with pytest.raises(ValueError, match="path to a torchvision-format"):
        build_backbone(dataclasses.replace(BackboneConfig(), name="resnet18", pretrained="imagenet"))

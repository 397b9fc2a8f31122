"""A "model soup": the uniform average of the weights of several model files of one configuration.

    python bench/model_soup.py OUT.safetensors A.safetensors B.safetensors [C.safetensors ...]

Fine-tunes of one starting model (the same ``train.init``, recipe and schedule, different seeds or one change each)
often lie in one basin of the loss, where the average of their weights can be better than each of them (Wortsman et
al., "Model soups", ICML 2022). It costs nothing at inference: the network is the same. Floating-point tensors are
averaged; integer ones (BatchNorm counters) must be equal. The files must have the same configuration; the
output names its ingredients in its metadata and is written atomically.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.config import to_dict  # noqa: E402
from planesegnet.errors import ModelFileError  # noqa: E402
from planesegnet.model.checkpoint import read_model_file, save_model_file  # noqa: E402


def soup(paths: list[Path]) -> tuple[object, dict]:
    """-> (the first file's ModelConfig, the averaged state dict). Raises ModelFileError naming the file that does
    not fit the first one (configuration, tensor names or shapes)."""
    cfg0, state0, _ = read_model_file(paths[0])
    sums = {k: v.double() if v.is_floating_point() else v for k, v in state0.items()}
    for path in paths[1:]:
        cfg, state, _ = read_model_file(path)
        if to_dict(cfg) != to_dict(cfg0):
            raise ModelFileError(f"{path}: its configuration differs from {paths[0]}'s; only one network's weights "
                                 "can be averaged")
        if state.keys() != state0.keys():
            raise ModelFileError(f"{path}: other tensor names than {paths[0]}")
        for k, v in state.items():
            if v.shape != state0[k].shape:
                raise ModelFileError(f"{path}: {k} has shape {tuple(v.shape)}, {paths[0]} {tuple(state0[k].shape)}")
            if v.is_floating_point():
                sums[k] = sums[k] + v.double()
            elif not torch.equal(v, state0[k]):
                raise ModelFileError(f"{path}: integer tensor {k} differs from {paths[0]}'s; it cannot be averaged")
    n = len(paths)
    return cfg0, {k: (v / n).to(state0[k].dtype) if state0[k].is_floating_point() else v for k, v in sums.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("models", type=Path, nargs="+")
    args = p.parse_args(argv)
    if len(args.models) < 2:
        p.error("give at least two model files to average")
    try:
        cfg, state = soup(args.models)
    except ModelFileError as e:
        print(f"model_soup: {e}", file=sys.stderr)
        return 1
    save_model_file(args.out, state, cfg, metadata={
        "name": f"soup of {len(args.models)} models", "soup_of": [str(m) for m in args.models]})
    print(f"{args.out}: the average of {len(args.models)} models ({len(state)} tensors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

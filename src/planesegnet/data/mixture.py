"""Several training datasets drawn by weight (``train.data`` as a list; docs/TRAINING.md, "Training on mixtures").

    sources = data_sources(cfg.train.data)            # DataSource entries, names filled in, files checked
    mixture = MixtureDataset([PlaneDataset.from_path(s.annotations, ...) for s in sources], sources)
    item = mixture[(epoch, source, index, draw)]      # what engine.sampler.MixtureBatchSampler yields

The key carries ``draw`` (the sample's position in its epoch) because a heavily weighted small dataset is drawn
more often than it has images: each draw of the same image gets its own augmentation, a pure function of
(seed, epoch, index, draw) (``PlaneDataset.rng_for``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence, Union

import torch

from ..config import DataSource
from ..errors import InputError
from .coco import PlaneDataset, SkippedItem, TrainItem


def source_name(annotations: str) -> str:
    """A short name for logs: the folder name, or the file's stem (its folder's name for annotations.json)."""
    p = Path(annotations)
    if p.suffix.lower() == ".json":
        return p.parent.name if p.stem == "annotations" and p.parent.name else p.stem
    return p.name or str(p)


def data_sources(data: Union[str, Sequence[DataSource]], images: str = "") -> list[DataSource]:
    """``train.data`` (a path, or DataSource entries) -> DataSource entries with unique names, each checked to
    exist; an error names the entry (``train.data[1] (labels/tum.json): no such ...``)."""
    from dataclasses import replace

    if isinstance(data, str):
        entries = [DataSource(annotations=data, images=images, weight=1.0)]
        where = ["train.data"]
    else:
        if images:
            raise InputError(f"train.images={images}: it applies to a single train.data path; with a list, give "
                             "each entry its own images: DIR")
        entries = list(data)
        where = [f"train.data[{k}] ({e.annotations})" for k, e in enumerate(entries)]
    out, taken = [], set()
    for entry, at in zip(entries, where):
        path = Path(entry.annotations)
        if not path.exists():
            raise InputError(f"{at}: {path}: no such dataset folder or annotation file")
        if path.is_dir() and not (path / "annotations.json").is_file():
            raise InputError(f"{at}: {path}: no annotations.json in this folder")
        if entry.images and not Path(entry.images).is_dir():
            raise InputError(f"{at}: images {entry.images}: no such folder")
        name = entry.name or source_name(entry.annotations)
        base, k = name, 2
        while name in taken:  # two folders of the same name: synth, synth_2
            name, k = f"{base}_{k}", k + 1
        taken.add(name)
        out.append(replace(entry, name=name))
    return out


class MixtureDataset(torch.utils.data.Dataset):
    """PlaneDatasets behind one key space: ``mixture[(epoch, source, index, draw)]`` is
    ``datasets[source][(epoch, index, draw)]``. ``len`` is the sum of the sizes (one mixture epoch draws as many
    samples as all the datasets have images together)."""

    def __init__(self, datasets: Sequence[PlaneDataset], sources: Sequence[DataSource]):
        if len(datasets) != len(sources) or not datasets:
            raise ValueError(f"{len(datasets)} datasets for {len(sources)} sources")
        self.datasets = list(datasets)
        self.sources = list(sources)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sources]

    @property
    def sizes(self) -> list[int]:
        return [len(d) for d in self.datasets]

    @property
    def weights(self) -> list[float]:
        return [float(s.weight) for s in self.sources]

    def __len__(self) -> int:
        return sum(self.sizes)

    def __getitem__(self, key) -> Union[TrainItem, SkippedItem]:
        epoch, source, index, draw = key
        return self.datasets[source][(epoch, index, draw)]

    def summary(self) -> str:
        """One line per dataset: what was kept and skipped, its weight and share of the draws."""
        total = sum(self.weights)
        lines = []
        for name, ds, w in zip(self.names, self.datasets, self.weights):
            lines.append(f"[{name}] weight {w:g} ({100 * w / total:.1f} % of the samples): {ds.report.summary()}")
        return "training mixture of {} datasets:\n  ".format(len(self.datasets)) + "\n  ".join(lines)


__all__ = ["MixtureDataset", "data_sources", "source_name"]

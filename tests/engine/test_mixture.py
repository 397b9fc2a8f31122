"""Training on several datasets drawn by weight: the sampler's proportions, shards and resumption, the config's
list form, and a mixture run that resumes exactly."""
import csv
import math

import numpy as np
import pytest
import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.config import DataSource, load_config
from planesegnet.data.mixture import MixtureDataset, data_sources, source_name
from planesegnet.engine.sampler import MixtureBatchSampler
from planesegnet.engine.trainer import Trainer
from planesegnet.errors import InputError
from planesegnet.model.checkpoint import read_model_file

QUIET = dict(progress=False, log=lambda m: None)


def _keys(sampler, epoch, start_batch=0):
    sampler.set_epoch(epoch, start_batch=start_batch)
    return [key for batch in sampler for key in batch]


def test_datasets_are_drawn_in_proportion_to_their_weights_not_their_sizes():
    sizes, weights = [10, 200, 37], [0.6, 0.3, 0.1]
    sampler = MixtureBatchSampler(sizes, weights, global_batch_size=8, seed=4)
    epochs = 20
    draws = [s for e in range(epochs) for _, s, _, _ in _keys(sampler, e)]
    n = len(draws)
    assert n == epochs * (sum(sizes) // 8) * 8  # an epoch draws as many samples as the datasets have images
    counts = np.bincount(draws, minlength=3)
    for s, w in enumerate(weights):
        p = w / sum(weights)
        # each draw is an independent Bernoulli(p) trial for dataset s, so its count is Binomial(n, p) with
        # standard deviation sqrt(n p (1 - p)) (~34 draws here); 5 of them is exceeded with probability ~6e-7,
        # whichever seed or NumPy build, while drawing by size instead (p = 10/247 for dataset 0) is ~80 away
        sigma = math.sqrt(n * p * (1 - p))
        assert abs(counts[s] - n * p) < 5 * sigma, (s, counts[s], n * p, sigma)
    sigma0 = math.sqrt(n * 0.6 * 0.4)
    assert abs(counts[0] - n * sizes[0] / sum(sizes)) > 20 * sigma0  # the test tells the two apart
    # drawn_counts (what the log reports) counts exactly the yielded keys
    assert sampler.drawn_counts(epochs * sampler.batches_per_epoch).tolist() == counts.tolist()


def test_each_dataset_is_visited_in_permutations():
    sampler = MixtureBatchSampler([5, 50], [0.9, 0.1], global_batch_size=5, seed=0)
    keys = _keys(sampler, 0)
    small = [index for _, s, index, _ in keys if s == 0]
    # 55 draws, ~50 from the 5 images of dataset 0: every image once in each block of 5 before any repeats
    for lo in range(0, len(small) - len(small) % 5, 5):
        assert sorted(small[lo:lo + 5]) == [0, 1, 2, 3, 4]
    big = [index for _, s, index, _ in keys if s == 1]
    assert len(set(big)) == len(big)  # fewer draws than images: no repeat within the epoch
    assert [draw for *_, draw in keys] == list(range(len(keys)))  # each draw's position: its own augmentation


def test_shards_are_disjoint_slices_of_the_single_process_batches():
    kw = dict(sizes=[7, 30], weights=[1.0, 3.0], seed=2)
    single = MixtureBatchSampler(kw["sizes"], kw["weights"], global_batch_size=6, seed=kw["seed"])
    shards = [MixtureBatchSampler(kw["sizes"], kw["weights"], global_batch_size=6, rank=r, world_size=3,
                                  seed=kw["seed"]) for r in range(3)]
    for epoch in range(2):
        for s in (single, *shards):
            s.set_epoch(epoch)
        for whole, *parts in zip(single, *shards):
            assert whole == [k for part in parts for k in part] and all(len(p) == 2 for p in parts)
            positions = [draw for part in parts for *_, draw in part]
            assert len(set(positions)) == 6  # no sample is trained twice by two processes


def test_resume_continues_the_same_sequence():
    a = MixtureBatchSampler([12, 9], [0.5, 0.5], global_batch_size=4, seed=7)
    a.set_epoch(3)
    full = list(a)
    a.set_epoch(3, start_batch=2)
    assert len(a) == len(full) - 2 and list(a) == full[2:]
    again = MixtureBatchSampler([12, 9], [0.5, 0.5], global_batch_size=4, seed=7)
    again.set_epoch(3)
    assert list(again) == full  # a pure function of (seed, epoch): a fresh process computes the same
    other = MixtureBatchSampler([12, 9], [0.5, 0.5], global_batch_size=4, seed=8)
    other.set_epoch(3)
    assert list(other) != full
    a.set_epoch(4)
    assert list(a) != full  # a new draw each epoch


def test_sampler_rejects_bad_weights():
    with pytest.raises(ValueError, match="not all 0"):
        MixtureBatchSampler([3, 3], [0.0, 0.0], global_batch_size=2)
    with pytest.raises(ValueError, match=">= 0"):
        MixtureBatchSampler([3, 3], [1.0, -1.0], global_batch_size=2)
    with pytest.raises(ValueError, match="no images"):
        MixtureBatchSampler([3, 0], [1.0, 1.0], global_batch_size=2)
    assert MixtureBatchSampler([3, 5], [1.0, 0.0], global_batch_size=2).drawn_counts(4).tolist() == [8, 0]


# ---------------------------------------------------------------------------------------------- config
def test_config_list_form_from_yaml_and_overrides(tmp_path):
    yaml_file = tmp_path / "mix.yaml"
    yaml_file.write_text("base: planesegnet_lite\ntrain:\n  data:\n"
                         "    - {annotations: a/annotations.json, images: a, weight: 0.6}\n"
                         "    - {annotations: b.json, weight: 0.4, name: real}\n"
                         "    - c\n")
    cfg = load_config(yaml_file)
    assert cfg.train.data == (DataSource("a/annotations.json", "a", 0.6), DataSource("b.json", "", 0.4, "real"),
                              DataSource("c", "", 1.0))
    over = load_config("planesegnet_lite", ["train.data=[{annotations: x, weight: 2}, {annotations: y}]"])
    assert over.train.data == (DataSource("x", weight=2.0), DataSource("y"))
    # the single form is a plain string, as always
    assert load_config("planesegnet_lite", ["train.data=data/synth"]).train.data == "data/synth"
    assert load_config("planesegnet_lite").train.data == ""


@pytest.mark.parametrize("value, message", [
    ("[{annotations: a, weight: 1}, {annotations: b, weight: -0.5}]", r"train\.data\[1\] \(b\): weight -0.5"),
    ("[{annotations: a, weight: .nan}]", r"train\.data\[0\] \(a\): weight nan"),
    ("[{annotations: a}, {images: b}]", r"train\.data\[1\]: no annotations"),
    ("[{annotations: a, wieght: 2}]", r"unknown config key train\.data\[0\]\.wieght"),
    ("[{annotations: a, weight: 0}]", r"every weight is 0"),
    ("[{annotations: a, name: x}, {annotations: b, name: x}]", r"name 'x' is given to more than one"),
    ("[]", r"non-empty list"),
    ("[{annotations: a, weight: lots}]", r"train\.data\[0\]\.weight: expected a number"),
])
def test_config_errors_name_the_entry(value, message):
    with pytest.raises(ValueError, match=message):
        load_config("planesegnet_lite", [f"train.data={value}"])


def test_missing_files_name_the_entry(tmp_path):
    a = write_toy_dataset(tmp_path / "a", count=2)
    sources = data_sources((DataSource(str(a)), DataSource(str(a / "annotations.json"), str(a))))
    assert [s.name for s in sources] == ["a", "a_2"]  # default names from the paths, made unique
    with pytest.raises(InputError, match=r"train\.data\[1\] \(.*nope.json\): .*no such dataset folder"):
        data_sources((DataSource(str(a)), DataSource(str(tmp_path / "nope.json"))))
    with pytest.raises(InputError, match=r"train\.data\[0\] .*images .*missing_dir: no such folder"):
        data_sources((DataSource(str(a), str(tmp_path / "missing_dir")),))
    with pytest.raises(InputError, match=r"train\.images=.*each entry its own images"):
        data_sources((DataSource(str(a)),), images=str(a))
    # the trainer checks before it builds anything
    cfg = tiny_config(a, tmp_path / "run", f"train.data=[{{annotations: {a}}}, {{annotations: {tmp_path}/b.json}}]")
    with pytest.raises(InputError, match=r"train\.data\[1\]"):
        Trainer(cfg, **QUIET)
    assert source_name("labels/tum/annotations.json") == "tum" and source_name("x/real.json") == "real"


# ---------------------------------------------------------------------------------------------- training
def test_mixture_training_resumes_exactly_and_logs_the_draws(tmp_path):
    a = write_toy_dataset(tmp_path / "synth", count=3, seed=1)
    b = write_toy_dataset(tmp_path / "real", count=6, seed=2, planes=(2, 3))
    mix = f"train.data=[{{annotations: {a}, weight: 3}}, {{annotations: {b}/annotations.json, weight: 1}}]"
    # 9 images, batch 2: 4 iterations per mixture epoch; 6 iterations cross an epoch boundary; stop at 3
    common = (mix, "train.batch_size=2", "train.max_iters=6", "train.lr=1e-3", "train.log_every=1")
    full = Trainer(tiny_config(a, tmp_path / "full", *common), **QUIET).train()
    part = Trainer(tiny_config(a, tmp_path / "part", *common), stop_at_iter=3, **QUIET).train()
    assert part.interrupted and part.iterations == 3
    resumed = Trainer(tiny_config(a, tmp_path / "part", *common), resume=True, **QUIET).train()
    assert resumed.iterations == 6
    _, w_full, meta = read_model_file(full.model_path)
    _, w_resumed, _ = read_model_file(resumed.model_path)
    different = [k for k in w_full if not torch.equal(w_full[k], w_resumed[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"

    sampler = MixtureBatchSampler([3, 6], [3, 1], global_batch_size=2, seed=0)
    expected = sampler.drawn_counts(6).tolist()
    assert [d["name"] for d in meta["data"]] == ["synth", "real"] and [d["drawn"] for d in meta["data"]] == expected
    assert [d["weight"] for d in meta["data"]] == [3.0, 1.0] and sum(expected) == 12
    for run in ("full", "part"):
        with open(tmp_path / run / "train_log.csv") as f:
            rows = list(csv.DictReader(f))
        assert [int(r["iter"]) for r in rows] == [1, 2, 3, 4, 5, 6]
        last = rows[-1]
        assert [int(last["drawn_synth"]), int(last["drawn_real"])] == expected


def test_mixture_dataset_keys_reach_their_dataset(tmp_path):
    from planesegnet.data.coco import PlaneDataset

    a = PlaneDataset.from_path(write_toy_dataset(tmp_path / "a", count=2, seed=1), input_size=(48, 64))
    b = PlaneDataset.from_path(write_toy_dataset(tmp_path / "b", count=3, seed=2), input_size=(48, 64))
    mix = MixtureDataset([a, b], data_sources((DataSource(str(tmp_path / "a")), DataSource(str(tmp_path / "b")))))
    assert len(mix) == 5 and mix.names == ["a", "b"] and mix.sizes == [2, 3]
    item = mix[(0, 1, 2, 17)]
    assert item.image_id == b.records[2].image_id
    assert "[a] weight 1 (50.0 % of the samples)" in mix.summary()

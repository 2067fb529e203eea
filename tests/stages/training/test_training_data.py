"""Streaming Zarr data sets, chunk-grouped epoch order, camera frames."""
from __future__ import annotations

import json

import numpy as np
import pytest
import zarr
from PIL import Image

from stages.training.data import (CameraFrames, RadarFrames, TeacherTokens, chunk_shuffled_order,
                                  load_stats)


def _ids(root, seq):
    return [str(x) for x in zarr.open_group(str(root / "parts" / seq / "radar.zarr"))["frame_id"][:]]


def test_radar_frames_are_standardised_with_train_stats(artifacts_small):
    root = artifacts_small["project"].path
    stats = load_stats(root / "stats.json")
    ids = _ids(root, "2")[3:9] + _ids(root, "4")[:2]
    ds = RadarFrames(root, ids, stats)
    raw = zarr.open_group(str(root / "parts" / "2" / "radar.zarr"))["radar"][5]
    expected = (raw - np.array(stats["mean"])[:, None, None]) / np.array(stats["std"])[:, None, None]
    assert len(ds) == 8 and ds[2].dtype.is_floating_point
    np.testing.assert_allclose(ds[2].numpy(), expected, rtol=1e-5, atol=1e-5)
    assert ds.chunk_key(2) == ("2", 1)          # fixture chunks hold 4 frames
    assert ds[7].shape == (5, 32, 32)


def test_reading_decodes_each_chunk_once(artifacts_small, monkeypatch):
    root = artifacts_small["project"].path
    ids = _ids(root, "1")
    ds = RadarFrames(root, ids, load_stats(root / "stats.json"), cache_chunks=4)
    arr = ds._open("1")
    reads = []

    class Counting:
        chunks = arr.chunks
        shape = arr.shape

        def __getitem__(self, key):
            reads.append(key)
            return arr[key]

    ds._arrays["1"] = Counting()
    for i in chunk_shuffled_order(ds, seed=0, epoch=0, window=4):
        ds[i]
    assert len(reads) == len(ids) // 4           # 16 frames, 4 chunks, each decoded once


def test_epoch_order_is_a_deterministic_permutation(artifacts_small):
    root = artifacts_small["project"].path
    ids = [i for s in ("1", "2", "3") for i in _ids(root, s)]
    ds = TeacherTokens(artifacts_small["teacher"].path, ids)
    a = chunk_shuffled_order(ds, seed=3, epoch=0)
    assert sorted(a) == list(range(len(ds)))
    assert a == chunk_shuffled_order(ds, seed=3, epoch=0)
    assert a != chunk_shuffled_order(ds, seed=3, epoch=1)
    assert a != list(range(len(ds)))


def test_missing_frame_and_bad_stats_are_clear_errors(artifacts_small, tmp_path):
    root = artifacts_small["project"].path
    with pytest.raises(KeyError, match=r"'1/99999' is not in .*parts/1/radar.zarr"):
        RadarFrames(root, ["1/99999"], load_stats(root / "stats.json"))
    bad = tmp_path / "stats.json"
    bad.write_text(json.dumps({"channel": ["a", "b"], "mean": [0.0], "std": [1.0, 1.0]}))
    with pytest.raises(ValueError, match="stats.json: not a valid stats file"):
        load_stats(bad)
    with pytest.raises(ValueError, match="stats have 2 channels, radar.zarr has 5"):
        RadarFrames(root, ["1/00000"], {"channel": ["a", "b"], "mean": [0, 0], "std": [1, 1]})


def test_camera_frames_use_the_left_eye(tmp_path):
    img = np.zeros((20, 40, 3), np.uint8)
    img[:, :20, 0] = 255      # left eye red
    img[:, 20:, 2] = 255      # right eye blue
    Image.fromarray(img).save(tmp_path / "s.png")
    x = CameraFrames([{"files": {"camera": str(tmp_path / "s.png")}}], size=(8, 6))[0]
    assert x.shape == (3, 8, 6)
    assert np.allclose(x[0].numpy(), 1.0) and np.allclose(x[2].numpy(), -1.0)


def test_epoch_batches_cover_every_sample_and_group_by_length():
    import torch

    from stages.training.data import epoch_batches

    rng = np.random.default_rng(0)
    lengths = rng.integers(8, 80, size=1000).tolist()

    def padding(batches):
        return 1 - sum(lengths[i] for b in batches for i in b) / \
            sum(len(b) * max(lengths[i] for i in b) for b in batches)

    plain, grouped = (epoch_batches(lengths, 16, seed=0, epoch=2, group=g) for g in (0, 50))
    for batches in (plain, grouped):
        assert sorted(i for b in batches for i in b) == list(range(1000))
        assert len(batches) == 63 and sorted(map(len, batches))[1:] == [16] * 62
    assert padding(plain) > 0.3 and padding(grouped) < 0.05
    # group 0 is the plain shuffle finetune always used; grouped batches are deterministic and
    # change with the epoch and the seed.
    first = torch.randperm(1000, generator=torch.Generator().manual_seed(2)).tolist()[:16]
    assert plain[0] == first
    assert grouped == epoch_batches(lengths, 16, seed=0, epoch=2, group=50)
    assert grouped != epoch_batches(lengths, 16, seed=0, epoch=3, group=50)
    assert grouped != epoch_batches(lengths, 16, seed=1, epoch=2, group=50)


def test_grouped_loss_scale_weighs_every_token_alike_over_an_epoch():
    """Scaled by `grouped_loss_scale`, the batches' weighted token means sum to the same epoch
    loss however the captions are grouped, class weights included; the token count alone as the
    caption's mass (the scaling before) is not partition-independent once tokens are weighted."""
    from stages.training.data import epoch_batches, grouped_loss_scale

    rng = np.random.default_rng(1)
    lengths = rng.integers(8, 80, size=320).tolist()
    # class words weigh 3; their share differs from caption to caption, and they are harder
    weights = [np.where(rng.random(n) < rng.uniform(0, 0.6), 3.0, 1.0) for n in lengths]
    losses = [rng.random(len(w)) * w for w in weights]
    mass = [float(w.sum()) for w in weights]

    def epoch_loss(batches, mass):
        mean_mass = sum(mass) / len(mass)
        return sum(grouped_loss_scale(mass, b, mean_mass)
                   * sum(float(weights[j] @ losses[j]) for j in b)
                   / sum(float(weights[j].sum()) for j in b) for b in batches)

    plain, grouped = (epoch_batches(lengths, 16, seed=0, epoch=0, group=g) for g in (0, 10))
    assert epoch_loss(plain, mass) == pytest.approx(epoch_loss(grouped, mass), rel=1e-9)
    by_length = [epoch_loss(b, [float(n) for n in lengths]) for b in (plain, grouped)]
    assert by_length[0] != pytest.approx(by_length[1], rel=1e-9)  # off by ~2e-5 here

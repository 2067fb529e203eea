"""The head's reference points (decision 0193): every memory cell's centre in range and
azimuth, the box read-out relative to it, the queries taken from the most object-like cells."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stages.detection.head import SCALES, cell_refs
from stages.nn.detr_head import DetrHead, SetCriterion

DEMO_AXES = (np.arange(64) * 1.8515625, np.linspace(53, -53, 27))


def test_cell_centres_follow_the_bin_coordinates():
    refs = cell_refs([(8, 4), (1, 1)], DEMO_AXES, (64, 27))
    assert refs.shape == (33, 2)
    # first cell of the 8 x 4 map: range bins 0-7 (centre index 3.5), azimuth bins 0-6.75
    assert refs[0, 0] * SCALES["range_m"] == pytest.approx(3.5 * 1.8515625, abs=1e-4)
    assert refs[0, 1] * SCALES["azimuth_deg"] == pytest.approx(53 - 2.875 * 106 / 26, abs=1e-3)
    # row-major: the second cell is the next azimuth column, same range
    assert refs[1, 0] == refs[0, 0] and refs[1, 1] < refs[0, 1]
    # one cell covering everything sits at the grid's centre: 0 deg, mid range
    assert refs[-1, 1] == pytest.approx(0, abs=1e-6)
    assert refs[-1, 0] * SCALES["range_m"] == pytest.approx(31.5 * 1.8515625, abs=1e-4)


def _head(refs, n_queries=3):
    torch.manual_seed(0)
    return DetrHead([16], [len(refs)], 2, refs, SCALES["azimuth_deg"], d_model=16,
                    n_queries=n_queries, layers=2, heads=2, ffn=32)


def test_a_fresh_head_predicts_the_cell_centres_it_picked():
    refs = torch.tensor([[0.2, 0.1], [0.5, -0.3], [0.8, 0.0], [0.4, 0.6]])
    out = _head(refs)([torch.randn(2, 4, 16)])
    dense_boxes = out["dense"][1][0]
    a = refs[:, 1] * math.radians(SCALES["azimuth_deg"])
    # offsets start at zero: range, azimuth at the centre, x/y its Cartesian point
    assert torch.allclose(dense_boxes[:, :2], refs)
    assert torch.allclose(dense_boxes[:, 2], refs[:, 0] * torch.cos(a), atol=1e-6)
    assert torch.allclose(dense_boxes[:, 3], refs[:, 0] * torch.sin(a), atol=1e-6)
    for _, boxes in out["layers"]:
        for q in boxes[0, :, :2]:             # each query sits on one of the cell centres
            assert torch.isclose(refs, q).all(-1).any()


def test_queries_come_from_the_most_object_like_cells():
    refs = torch.tensor([[0.1 * i, 0.0] for i in range(1, 7)])
    head = _head(refs, n_queries=2)
    logits = torch.zeros(1, 6, 3)
    logits[0, :, -1] = torch.tensor([5.0, -5.0, 5.0, 5.0, -4.0, 5.0])    # "no object"
    head.dense_class.forward = lambda x: logits.expand(x.shape[0], -1, -1)
    with torch.no_grad():
        out = head([torch.randn(1, 6, 16)])
    picked = sorted(round(float(v), 4) for v in out["layers"][0][1][0, :, 0])
    assert picked == [0.2, 0.5]                # cells 1 and 4: the least "no object"


def test_a_memory_smaller_than_the_queries_offers_cells_repeatedly():
    refs = torch.tensor([[0.3, 0.2], [0.6, -0.2]])
    out = _head(refs, n_queries=5)([torch.randn(3, 2, 16)])
    logits, boxes = out["layers"][-1]
    assert logits.shape == (3, 5, 3) and boxes.shape == (3, 5, 8)


def test_the_dense_proposals_are_trained_too():
    refs = torch.tensor([[0.2, 0.1], [0.5, -0.3], [0.8, 0.0], [0.4, 0.6]])
    head = _head(refs)
    out = head([torch.randn(2, 4, 16)])
    targets = [(torch.tensor([0]), torch.tensor([[0.5, -0.3, 0.4, -0.1, 0.9, 0.4, 0.0, 1.0]])),
               (torch.tensor([], dtype=torch.long), torch.zeros(0, 8))]
    with_dense = SetCriterion(2, n_cells=4)(out, targets)
    without = SetCriterion(2)(out, targets)
    assert float(with_dense) > float(without) > 0
    with_dense.backward()
    assert head.dense_box[-1].weight.grad.abs().sum() > 0


def test_the_local_map_is_sampled_around_each_reference():
    # a 32 x 14 map whose channels hold each cell's own (range, azimuth) index: the 3 x 3
    # patch around a cell centre reads back that cell and its neighbours
    fine = cell_refs([(32, 14)], DEMO_AXES, (64, 27))
    head = DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                    SCALES["azimuth_deg"], d_model=16, n_queries=5, layers=2, heads=2, ffn=32,
                    local=(2, (32, 14), fine))
    fmap = torch.stack([torch.arange(32.0)[:, None].expand(32, 14),
                        torch.arange(14.0)[None, :].expand(32, 14)]).unsqueeze(0)
    out = head([torch.randn(2, 32, 16), torch.randn(2, 32 * 14, 2)])
    assert out["layers"][-1][1].shape == (2, 5, 8)
    head.local_proj = torch.nn.Identity()
    rng, az = head.sample_local(fmap, fine[[20 * 14 + 5]].unsqueeze(0)).reshape(2, 9)
    assert torch.allclose(rng, torch.tensor([19.0] * 3 + [20.0] * 3 + [21.0] * 3), atol=1e-4)
    assert torch.allclose(az, torch.tensor([4.0, 5.0, 6.0] * 3), atol=1e-4)


def test_the_window_sets_the_sampled_patch():
    fine = cell_refs([(32, 14)], DEMO_AXES, (64, 27))
    head = DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                    SCALES["azimuth_deg"], d_model=16, n_queries=5, layers=2, heads=2, ffn=32,
                    local=(2, (32, 14), fine), window=5)
    fmap = torch.stack([torch.arange(32.0)[:, None].expand(32, 14),
                        torch.arange(14.0)[None, :].expand(32, 14)]).unsqueeze(0)
    head.local_proj = torch.nn.Identity()
    rng, az = head.sample_local(fmap, fine[[20 * 14 + 5]].unsqueeze(0)).reshape(2, 25)
    assert torch.allclose(rng, torch.arange(18.0, 23.0).repeat_interleave(5), atol=1e-4)
    assert torch.allclose(az, torch.arange(3.0, 8.0).repeat(5), atol=1e-4)


def test_the_input_frame_can_be_the_local_map():
    from schemas.detect import DetectConfig
    from stages.detection.head import build_head, memory_levels
    from stages.nn.radar_encoder import RadarEncoder

    torch.manual_seed(0)
    encoder = RadarEncoder(5, grid=(2, 2), output_stride=8).eval()
    x = torch.randn(2, 5, 64, 27)
    levels = memory_levels(encoder, x, "pyramid", "input")
    assert torch.equal(levels[-1], x.flatten(2).transpose(1, 2))     # bins, channels
    head = build_head(DetectConfig(local="input", window=5, d_model=16, ffn=32, n_queries=4),
                      encoder, (64, 27), DEMO_AXES)
    assert head.local == (5, (64, 27))
    out = head(levels)["layers"][-1]
    assert out[1].shape == (2, 4, 8)



def test_peak_proposals_start_the_queries_on_the_strongest_local_maxima():
    """`proposals: peaks` (decision 0219): queries start at the frame's strongest 3 x 3 local
    power maxima, strongest first, at their bins' centres; a bin beside a stronger one is no
    peak however strong."""
    bins = cell_refs([(64, 27)], DEMO_AXES, (64, 27))
    torch.manual_seed(0)
    head = DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                    SCALES["azimuth_deg"], d_model=16, n_queries=3, layers=1, heads=2, ffn=32,
                    local=(5, (64, 27), bins), window=3, proposals="peaks")
    frame = torch.randn(1, 5, 64, 27) * 0.01
    frame[0, 0, 10, 5], frame[0, 0, 40, 20], frame[0, 0, 41, 20] = 5.0, 3.0, 4.0
    frame[0, 0, 60, 2] = 3.5
    frame[0, 1:, 30, 13] = 50.0                       # other channels do not make peaks
    refs = head.peak_refs(frame)
    assert torch.equal(refs[0], bins[[10 * 27 + 5, 41 * 27 + 20, 60 * 27 + 2]])
    with torch.no_grad():
        boxes = head([torch.randn(1, 32, 16), frame.flatten(2).transpose(1, 2)])["layers"][0][1]
    assert torch.allclose(boxes[0, :, :2], refs[0])   # a fresh read-out sits on its peak
    with pytest.raises(ValueError, match="local map"):
        DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                 SCALES["azimuth_deg"], proposals="peaks")


def test_per_doppler_peaks_sum_every_doppler_bin():
    """The per-Doppler input (66ch) has no total-power channel: `frame_power` sums the Doppler
    bins' linear power back into dB (as the 5-channel `power_db` does), so an object moving at
    any speed makes a peak, not only one in the first Doppler bin."""
    from stages.detection.head import power_stats
    from stages.nn.detr_head import frame_power

    g = torch.Generator().manual_seed(0)
    db = torch.randn(2, 4, 64, 27, generator=g) * 3 - 20           # 4 Doppler bins, dB
    names = [f"power_db_d{d:02d}" for d in range(4)] + ["range_m", "azimuth_deg"]
    mean, std = [-20.0, -19.0, -21.0, -20.5, 40.0, 0.0], [3.0, 2.5, 3.5, 0.0, 23.0, 30.0]
    spec = power_stats({"channel": names, "mean": mean, "std": std})
    assert torch.equal(spec[0], torch.tensor(mean[:4])) and spec[1][3] == 1.0   # 0 sd: centred
    x = torch.cat([(db - spec[0][:, None, None]) / spec[1][:, None, None],
                   torch.zeros(2, 2, 64, 27)], 1)
    want = 10 * torch.log10((10 ** (db / 10)).sum(1, keepdim=True))
    assert torch.allclose(frame_power(x, spec), want, atol=1e-4)
    assert torch.equal(frame_power(x), x[:, :1])                # 5ch: channel 0 as it is
    assert power_stats({"channel": ["power_db", "doppler_mean_mps"], "mean": [0, 0],
                        "std": [1, 1]}) is None
    assert power_stats({"channel": ["range_m", "power_db_d00"], "mean": [0, 0],
                        "std": [1, 1]}) is None                  # leading channels only

    bins = cell_refs([(64, 27)], DEMO_AXES, (64, 27))
    head = DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                    SCALES["azimuth_deg"], d_model=16, n_queries=1, layers=1, heads=2, ffn=32,
                    local=(6, (64, 27), bins), window=3, proposals="peaks", power_stats=spec)
    frame = x[:1].clone()
    frame[0, 2, 30, 13] = 30.0                  # an object in Doppler bin 2 only: +105 dB
    assert torch.equal(head.peak_refs(frame)[0, 0], bins[30 * 27 + 13])
    assert {"power_mean", "power_std"} <= set(head.state_dict())   # saved with the head


def test_peaks_are_ranked_against_their_range_rows_noise():
    """R^4 compensation makes far rows loud: a far noise spike below its row's spread loses to
    a near object well above its quiet row's, once the train row statistics are set."""
    bins = cell_refs([(64, 27)], DEMO_AXES, (64, 27))
    head = DetrHead([16], [32], 2, cell_refs([(8, 4)], DEMO_AXES, (64, 27)),
                    SCALES["azimuth_deg"], d_model=16, n_queries=1, layers=1, heads=2, ffn=32,
                    local=(5, (64, 27), bins), window=3, proposals="peaks")
    g = torch.Generator().manual_seed(0)
    spread = torch.linspace(0.1, 3.0, 64)[:, None]              # far rows noisier
    train = torch.randn(200, 64, 27, generator=g) * spread + torch.linspace(0, 5, 64)[:, None]
    frame = torch.zeros(1, 5, 64, 27)
    frame[0, 0] = torch.linspace(0, 5, 64)[:, None]             # each row at its mean
    frame[0, 0, 5, 10] += 1.0                                   # near: 10 of its row's sd
    frame[0, 0, 60, 3] += 3.0                                   # far: about 1 sd
    assert torch.equal(head.peak_refs(frame)[0, 0], bins[60 * 27 + 3])   # raw power: the far one
    head.set_row_stats(train)
    assert torch.equal(head.peak_refs(frame)[0, 0], bins[5 * 27 + 10])
    assert "row_stats" in head.state_dict()                     # saved with the head


def test_a_frame_floor_ignores_a_weather_that_lifts_every_row():
    """`peak_floor: frame` (decision 0220): z-scores are measured from the frame's own row
    median, so a floor raised by 2 everywhere leaves the object's z as it was; from the train
    mean every bin of that frame gains 2 sd. `both` ranks as `train` and carries both."""
    bins = cell_refs([(64, 27)], DEMO_AXES, (64, 27))
    refs = cell_refs([(8, 4)], DEMO_AXES, (64, 27))
    kw = dict(d_model=16, n_queries=1, layers=1, heads=2, ffn=32, local=(5, (64, 27), bins),
              window=3, proposals="peaks")
    g = torch.Generator().manual_seed(0)
    train = torch.randn(100, 64, 27, generator=g)
    frame = torch.randn(1, 5, 64, 27, generator=g) * 0.01
    frame[0, 0, 20, 7] += 6.0
    lifted = frame.clone()
    lifted[:, 0] += 2.0
    z = {}
    for floor in ("train", "frame", "both"):
        head = DetrHead([16], [32], 2, refs, SCALES["azimuth_deg"], peak_floor=floor, **kw)
        head.set_row_stats(train)
        for name, x in (("calm", frame), ("lifted", lifted)):
            ref, z[floor, name] = head.peak_refs(x, with_score=True)
            assert torch.equal(ref[0, 0], bins[20 * 27 + 7])
    assert abs(float(z["train", "lifted"] - z["train", "calm"]) - 2.0) < 0.1
    assert abs(float(z["frame", "lifted"] - z["frame", "calm"])) < 1e-3
    assert z["both", "lifted"].shape == (1, 1, 2)
    assert torch.allclose(z["both", "lifted"][..., 0], z["train", "lifted"][..., 0])
    assert torch.allclose(z["both", "lifted"][..., 1], z["frame", "lifted"][..., 0])
    assert "frame_row_stats" in head.state_dict()              # saved with the head
    with pytest.raises(ValueError, match="peak_floor"):
        DetrHead([16], [32], 2, refs, SCALES["azimuth_deg"], peak_floor="cfar", **kw)


def test_targets_the_frame_does_not_show_are_not_trained_on():
    """`detect.target_min_z` (decision 0221): an object whose 3 x 3 bins stay below the row
    z-score is dropped from the set loss; one a bin beside its own lifts is kept."""
    from stages.detect import target_tensors
    from stages.detection.head import encode_target, visible_targets

    r_axis, a_axis = DEMO_AXES
    z = torch.zeros(2, 64, 27)
    z[0, 21, 8] = 4.0                                  # next to object A's bin (20, 7)
    z[1, 40, 3] = 2.5                                  # object C's bin, below the gate
    def obj(cls, ri, ai):
        return encode_target({"class": cls, "range_m": float(r_axis[ri]), "azimuth_deg":
                              float(a_axis[ai]), "x": 0, "y": 0, "l": 4, "w": 2,
                              "heading_deg": 0})
    targets = [target_tensors([obj("Sedan", 20, 7), obj("Bus or Truck", 50, 20)]),
               target_tensors([obj("Sedan", 40, 3)])]
    kept, dropped = visible_targets(targets, z, DEMO_AXES, 3.0)
    assert dropped == 2
    assert kept[0][0].tolist() == [0] and torch.equal(kept[0][1], targets[0][1][:1])
    assert len(kept[1][0]) == 0 and kept[1][1].shape == (0, 8)
    assert visible_targets(targets, z, DEMO_AXES, 2.0)[1] == 1        # C is kept at z 2


def test_peak_queries_can_carry_their_score_and_skip_the_dense_loss():
    from schemas.detect import DetectConfig
    from stages.detect import dense_cells

    bins = cell_refs([(64, 27)], DEMO_AXES, (64, 27))
    kw = dict(d_model=16, n_queries=2, layers=1, heads=2, ffn=32, local=(5, (64, 27), bins),
              window=3, proposals="peaks")
    refs = cell_refs([(8, 4)], DEMO_AXES, (64, 27))
    frame = torch.zeros(1, 5, 64, 27)
    frame[0, 0, 5, 5], frame[0, 0, 30, 20] = 2.0, 1.0
    _, z = DetrHead([16], [32], 2, refs, SCALES["azimuth_deg"], **kw).peak_refs(
        frame, with_score=True)
    assert z[0, :, 0].tolist() == [2.0, 1.0]
    torch.manual_seed(0)
    plain = DetrHead([16], [32], 2, refs, SCALES["azimuth_deg"], **kw)
    torch.manual_seed(0)
    scored = DetrHead([16], [32], 2, refs, SCALES["azimuth_deg"], peak_score=True, **kw)
    scored.load_state_dict(plain.state_dict(), strict=False)
    memory = [torch.randn(1, 32, 16), frame.flatten(2).transpose(1, 2)]
    with torch.no_grad():          # the score's embedding changes the query content
        assert not torch.allclose(plain(memory)["layers"][0][0], scored(memory)["layers"][0][0])
    assert dense_cells(DetectConfig(proposals="peaks", dense_loss=False), plain) == 0
    assert dense_cells(DetectConfig(proposals="peaks", dense_loss=True), plain) == 32
    assert dense_cells(DetectConfig(proposals="cells", dense_loss=False), plain) == 32  # needed


def test_class_balance_weights_rare_classes_up_to_a_cap():
    from stages.detect import class_weights
    from stages.detection.head import CLASSES

    train = [[[0, 0.1], [0, 0.2], [0, 0.3], [0, 0.4], [1, 0.5]], [[5, 0.1]]]  # 4 sedans
    assert class_weights(train, 0.0) is None
    w = class_weights(train, 0.5)
    assert w.shape == (len(CLASSES),)
    assert w[0] == 1.0 and w[1] == pytest.approx(2.0) and w[5] == pytest.approx(2.0)
    assert w[2] == 10.0                                # no train motorcycle: the cap
    crit = SetCriterion(len(CLASSES), class_weights=w, eos_coef=0.1)
    assert crit.class_weight[1] == pytest.approx(2.0) and crit.class_weight[-1] == 0.1

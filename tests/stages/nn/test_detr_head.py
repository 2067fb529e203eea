"""The DETR head's set loss: batched matching is the optimum, the loss is DETR's per-frame loss,
and with global normalisers the mean of the ranks' losses is the one-process loss."""
from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F

from stages.nn.detr_head import SetCriterion, match

K, Q = 3, 4


def _batch(seed=0, sizes=(2, 0, 3, 1, 4)):
    g = torch.Generator().manual_seed(seed)
    layers = 2
    outputs = [(torch.randn(len(sizes), Q, K + 1, generator=g, requires_grad=True),
                torch.rand(len(sizes), Q, 8, generator=g, requires_grad=True))
               for _ in range(layers)]
    targets = [(torch.randint(0, K, (n,), generator=g), torch.rand(n, 8, generator=g))
               for n in sizes]
    return outputs, targets


def _brute(logits, boxes, cls, box, w_class=1.0, w_l1=5.0):
    """(rows, cols) of the cheapest injective assignment, by enumeration."""
    with torch.no_grad():
        cost = w_l1 * torch.cdist(boxes, box, p=1) - w_class * logits.softmax(-1)[:, cls]
    best = min(itertools.permutations(range(Q), len(cls)),
               key=lambda rows: float(sum(cost[r, c] for c, r in enumerate(rows))))
    return list(best), list(range(len(cls)))


def test_batched_matching_is_the_optimum_of_every_frame_and_layer():
    outputs, targets = _batch()
    logits = torch.stack([lg for lg, _ in outputs])
    boxes = torch.stack([bx for _, bx in outputs])
    layer, frame, query, target = match(logits, boxes, targets, 1.0, 5.0)
    offsets = [0]
    for c, _ in targets:
        offsets.append(offsets[-1] + len(c))
    for lay in range(len(outputs)):
        for i, (cls, box) in enumerate(targets):
            sel = (layer == lay) & (frame == i)
            got = sorted(zip((target[sel] - offsets[i]).tolist(), query[sel].tolist()))
            rows, cols = _brute(logits[lay, i], boxes[lay, i], cls, box)
            assert got == sorted(zip(cols, rows)), (lay, i)


def _reference_loss(outputs, targets, crit):
    """DETR's loss spelled out frame by frame (brute-force matching)."""
    total = torch.zeros(())
    for logits, boxes in outputs:
        tgt = torch.full(logits.shape[:2], K, dtype=torch.long)
        pred, true = [], []
        for i, (cls, box) in enumerate(targets):
            if len(cls):
                rows, cols = _brute(logits[i], boxes[i], cls, box)
                tgt[i, rows] = cls[cols]
                pred.append(boxes[i, rows])
                true.append(box[cols])
        ce = F.cross_entropy(logits.reshape(-1, K + 1), tgt.reshape(-1),
                             weight=crit.class_weight)
        n = max(1, sum(len(c) for c, _ in targets))
        l1 = (torch.cat(pred) - torch.cat(true)).abs().sum() / n
        total = total + crit.w_class * ce + crit.w_l1 * l1
    return total


def test_loss_is_detrs_per_frame_loss():
    outputs, targets = _batch(seed=1)
    crit = SetCriterion(K, eos_coef=0.1)
    with torch.no_grad():
        assert crit({"layers": outputs}, targets).item() == pytest.approx(
            _reference_loss(outputs, targets, crit).item(), rel=1e-5)


def test_global_normalisers_make_ranks_average_to_the_one_process_loss():
    outputs, targets = _batch(seed=2, sizes=(4, 0, 3, 1, 0, 0))   # ranks get 7 and 1 boxes
    crit = SetCriterion(K, n_cells=Q)             # the first layer's tensors stand in for
    world = 2                                     # the dense proposals (Q cells)

    def out(r=None):
        sl = slice(None) if r is None else slice(r, None, world)
        layers = [(lg[sl], bx[sl]) for lg, bx in outputs]
        return {"layers": layers, "dense": layers[0]}

    whole = crit(out(), targets)
    assert float(whole) > float(SetCriterion(K)(out(), targets))      # the dense term counts
    norm = crit.normalisers(targets, Q) / world                     # the all-reduced mean
    ranks = [crit(out(r), targets[r::world], norm) for r in range(world)]
    assert float(sum(ranks) / world) == pytest.approx(float(whole), rel=1e-6)
    g_whole = torch.autograd.grad(whole, outputs[0][1])[0]
    g_ranks = torch.autograd.grad(sum(ranks) / world, outputs[0][1])[0]
    assert torch.allclose(g_whole, g_ranks, atol=1e-6)
    # Each rank normalising by its own box count (the old behaviour) is not the same loss.
    local = [crit(out(r), targets[r::world]) for r in range(world)]
    assert float(sum(local) / world) != pytest.approx(float(whole), rel=1e-3)


def test_the_position_weight_scales_range_azimuth_x_y_in_matching_and_loss():
    outputs, targets = _batch(seed=3)
    scale = torch.tensor([3.0] * 4 + [1.0] * 4)
    scaled_out = [(lg, bx * scale) for lg, bx in outputs]
    scaled_tgt = [(c, x * scale) for c, x in targets]
    with torch.no_grad():
        weighted = SetCriterion(K, w_pos=3.0)({"layers": outputs}, targets)
        assert weighted.item() == pytest.approx(
            _reference_loss(scaled_out, scaled_tgt, SetCriterion(K)).item(), rel=1e-5)
        assert weighted.item() != pytest.approx(
            SetCriterion(K)({"layers": outputs}, targets).item(), rel=1e-3)

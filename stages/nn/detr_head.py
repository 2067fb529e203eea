"""A DETR-style set-prediction head over the Stage-1 radar encoder's features (issue 13).

Memory: one or more levels of encoder features, each (B, N_l, C_l) — the layer4 cells before
pooling, the pooled radar tokens, or layer2+3+4 cells — projected to `d_model`, plus a learned
embedding per cell. `n_queries` learned object queries pass through a transformer decoder
(self-attention among queries, cross-attention to the memory); after every layer a shared
read-out gives class logits (the K-RADAR classes + "no object") and 8 box numbers:

    range/R, azimuth/A, x/R, y/R, l/S, w/S, sin(heading), cos(heading)

(R, A, S = `scales`). `SetCriterion` is DETR's loss: a Hungarian matching per frame
(scipy's linear_sum_assignment on class probability + L1 cost, the cost matrices of all
frames and layers built in one batched computation), then cross-entropy over all
queries (unmatched ones → "no object", down-weighted by `eos_coef`) and L1 over the matched
boxes, summed over the decoder layers (auxiliary losses).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

BOX_DIMS = 8  # range, azimuth, x, y, l, w, sin, cos (normalised)


class DetrHead(nn.Module):
    def __init__(self, level_dims: list[int], level_cells: list[int], n_classes: int,
                 d_model: int = 128, n_queries: int = 24, layers: int = 3, heads: int = 4,
                 ffn: int = 256, dropout: float = 0.0) -> None:
        super().__init__()
        if len(level_dims) != len(level_cells):
            raise ValueError(f"{len(level_dims)} level widths for {len(level_cells)} levels")
        self.n_classes = n_classes
        self.proj = nn.ModuleList(nn.Linear(c, d_model) for c in level_dims)
        self.cell_embed = nn.Parameter(torch.randn(sum(level_cells), d_model) * 0.02)
        self.level_cells = list(level_cells)
        self.memory_norm = nn.LayerNorm(d_model)
        self.queries = nn.Parameter(torch.randn(n_queries, d_model) * 0.02)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(d_model, heads, ffn, dropout, batch_first=True,
                                       norm_first=True) for _ in range(layers))
        self.out_norm = nn.LayerNorm(d_model)
        self.class_head = nn.Linear(d_model, n_classes + 1)
        self.box_head = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(),
                                      nn.Linear(d_model, d_model), nn.ReLU(),
                                      nn.Linear(d_model, BOX_DIMS))

    def memory(self, levels: list[Tensor]) -> Tensor:
        cells = [x.shape[1] for x in levels]
        if cells != self.level_cells:
            raise ValueError(f"DetrHead was built for {self.level_cells} memory cells per "
                             f"level, got {cells}")
        mem = torch.cat([p(x) for p, x in zip(self.proj, levels)], dim=1)
        return self.memory_norm(mem + self.cell_embed)

    def forward(self, levels: list[Tensor]) -> list[tuple[Tensor, Tensor]]:
        """[(logits (B, Q, K+1), boxes (B, Q, 8))] after each decoder layer, the last last."""
        mem = self.memory(levels)
        q = self.queries.unsqueeze(0).expand(mem.shape[0], -1, -1)
        outs = []
        for layer in self.layers:
            q = layer(q, mem)
            h = self.out_norm(q)
            outs.append((self.class_head(h), self.box_head(h)))
        return outs


def match(logits: Tensor, boxes: Tensor, targets: list[tuple[Tensor, Tensor]],
          w_class: float, w_l1: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The minimum-cost assignment of queries to targets in every frame of every layer.

    logits (L, B, Q, K+1) and boxes (L, B, Q, 8) stack L decoder layers; `targets` holds B
    frames. Cost: `w_l1`·L1(box) − `w_class`·p(class), built for all layers and frames in one
    batched computation (DETR's matcher); scipy's `linear_sum_assignment` then solves each
    (layer, frame) block. Returns flat index tensors (layer, frame, query, target), `target`
    indexing the frames' targets concatenated in order."""
    import numpy as np
    from scipy.optimize import linear_sum_assignment

    n_layers, b, q, _ = logits.shape
    sizes = [len(c) for c, _ in targets]
    if sum(sizes) == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty, empty, empty
    tgt_cls = torch.cat([c for c, _ in targets])
    tgt_box = torch.cat([x for _, x in targets]).to(boxes.dtype)
    with torch.no_grad():
        prob = logits.detach().float().softmax(-1)[..., tgt_cls]            # (L, B, Q, T)
        l1 = torch.cdist(boxes.detach().float().reshape(n_layers, b * q, -1),
                         tgt_box.float().expand(n_layers, -1, -1), p=1)
        cost = (w_l1 * l1.reshape(n_layers, b, q, -1) - w_class * prob).double().numpy()
    ends = np.cumsum(sizes)
    parts = []
    for layer in range(n_layers):
        for i, (end, size) in enumerate(zip(ends, sizes)):
            if size:
                rows, cols = linear_sum_assignment(cost[layer, i, :, end - size:end])
                parts.append(np.stack([np.full_like(rows, layer), np.full_like(rows, i), rows,
                                       cols + end - size]))
    idx = torch.from_numpy(np.concatenate(parts, axis=1).astype(np.int64))
    return idx[0], idx[1], idx[2], idx[3]


class SetCriterion(nn.Module):
    """DETR's set loss, summed over the decoder layers (auxiliary losses).

    Targets: a list (one per frame) of (classes (T,), boxes (T, 8)). Per layer: the class
    cross-entropy over all queries (unmatched ones → "no object", weighted `eos_coef`) as a
    weighted mean, plus `w_l1` × the L1 of the matched boxes per target box. Both denominators
    depend on the targets only (`normalisers`); under data parallelism the caller passes their
    mean over ranks (DETR all-reduces its box count), so that the gradients averaged over N
    ranks are the gradients of the one-process loss on the whole global batch."""

    def __init__(self, n_classes: int, w_class: float = 1.0, w_l1: float = 5.0,
                 eos_coef: float = 0.1) -> None:
        super().__init__()
        self.n_classes, self.w_class, self.w_l1 = n_classes, w_class, w_l1
        weight = torch.ones(n_classes + 1)
        weight[-1] = eos_coef
        self.register_buffer("class_weight", weight)

    def normalisers(self, targets: list[tuple[Tensor, Tensor]], n_queries: int) -> Tensor:
        """[total class weight of one layer's queries, number of target boxes] of a batch:
        in each frame min(Q, T) queries are matched (class weight 1), the rest are "no
        object" (weight `eos_coef`), whatever the predictions."""
        eos = float(self.class_weight[-1])
        matched = sum(min(n_queries, len(cls)) for cls, _ in targets)
        weight = matched + eos * (n_queries * len(targets) - matched)
        return torch.tensor([weight, float(sum(len(cls) for cls, _ in targets))],
                            dtype=torch.float64)

    def forward(self, outputs: list[tuple[Tensor, Tensor]],
                targets: list[tuple[Tensor, Tensor]], norm: Tensor | None = None) -> Tensor:
        logits = torch.stack([lg for lg, _ in outputs]).float()   # (L, B, Q, K+1)
        boxes = torch.stack([bx for _, bx in outputs]).float()    # (L, B, Q, 8)
        n_layers, b, q, k1 = logits.shape
        if norm is None:
            norm = self.normalisers(targets, q)
        ce_den, box_den = float(norm[0]), max(1.0, float(norm[1]))
        layer, frame, query, target = match(logits, boxes, targets, self.w_class, self.w_l1)
        tgt_cls = torch.full((n_layers, b, q), self.n_classes, dtype=torch.long)
        l1 = torch.zeros(())
        if len(target):
            all_cls = torch.cat([c for c, _ in targets])
            all_box = torch.cat([x for _, x in targets]).float()
            tgt_cls[layer, frame, query] = all_cls[target]
            l1 = (boxes[layer, frame, query] - all_box[target]).abs().sum() / box_den
        # Σ_layers of each layer's weighted-mean cross-entropy (every layer has the same
        # class-weight total, ce_den)
        ce = F.cross_entropy(logits.reshape(-1, k1), tgt_cls.reshape(-1),
                             weight=self.class_weight, reduction="sum") / ce_den
        return self.w_class * ce + self.w_l1 * l1

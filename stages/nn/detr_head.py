"""A DETR-style set-prediction head over the Stage-1 radar encoder's features (issue 13).

Memory: one or more levels of encoder features, each (B, N_l, C_l) — the layer4 cells before
pooling, the pooled radar tokens, or layer2+3+4 cells — projected to `d_model`, plus a learned
embedding per cell. `n_queries` learned object queries pass through a transformer decoder
(self-attention among queries, cross-attention to the memory); after every layer a shared
read-out gives class logits (the K-RADAR classes + "no object") and 8 box numbers:

    range/R, azimuth/A, x/R, y/R, l/S, w/S, sin(heading), cos(heading)

(R, A, S = `scales`). `SetCriterion` is DETR's loss: a Hungarian matching per frame
(scipy's linear_sum_assignment on class probability + L1 cost), then cross-entropy over all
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


def hungarian(logits: Tensor, boxes: Tensor, tgt_cls: Tensor, tgt_box: Tensor,
              w_class: float, w_l1: float) -> tuple[Tensor, Tensor]:
    """(query indices, target indices) of the minimum-cost assignment for one frame."""
    from scipy.optimize import linear_sum_assignment

    if len(tgt_cls) == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    with torch.no_grad():
        prob = logits.softmax(-1)[:, tgt_cls]                      # (Q, T)
        cost = w_l1 * torch.cdist(boxes, tgt_box, p=1) - w_class * prob
        rows, cols = linear_sum_assignment(cost.double().numpy())
    return torch.as_tensor(rows, dtype=torch.long), torch.as_tensor(cols, dtype=torch.long)


class SetCriterion(nn.Module):
    """DETR's set loss. Targets: a list (one per frame) of (classes (T,), boxes (T, 8))."""

    def __init__(self, n_classes: int, w_class: float = 1.0, w_l1: float = 5.0,
                 eos_coef: float = 0.1) -> None:
        super().__init__()
        self.n_classes, self.w_class, self.w_l1 = n_classes, w_class, w_l1
        weight = torch.ones(n_classes + 1)
        weight[-1] = eos_coef
        self.register_buffer("class_weight", weight)

    def layer_loss(self, logits: Tensor, boxes: Tensor,
                   targets: list[tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
        b, q, _ = logits.shape
        tgt_cls = torch.full((b, q), self.n_classes, dtype=torch.long)
        pred, true = [], []
        for i, (cls, box) in enumerate(targets):
            rows, cols = hungarian(logits[i], boxes[i], cls, box, self.w_class, self.w_l1)
            tgt_cls[i, rows] = cls[cols]
            pred.append(boxes[i, rows])
            true.append(box[cols])
        ce = F.cross_entropy(logits.reshape(b * q, -1), tgt_cls.reshape(-1),
                             weight=self.class_weight)
        n_boxes = max(1, sum(len(c) for c, _ in targets))
        l1 = (torch.cat(pred) - torch.cat(true)).abs().sum() / n_boxes
        return ce, l1

    def forward(self, outputs: list[tuple[Tensor, Tensor]],
                targets: list[tuple[Tensor, Tensor]]) -> Tensor:
        total = torch.zeros(())
        for logits, boxes in outputs:
            ce, l1 = self.layer_loss(logits, boxes, targets)
            total = total + self.w_class * ce + self.w_l1 * l1
        return total

"""A DETR-style set-prediction head over the Stage-1 radar encoder's features (issue 13),
with reference points taken from the memory cells (two-stage / anchor DETR, decision 0193).

Memory: one or more levels of encoder features, each (B, N_l, C_l) — the layer4 cells before
pooling, the pooled radar tokens, or layer2+3+4 (`fine`: layer1+2+3+4) cells — projected to
`d_model`, plus a learned embedding per cell and an embedding of the cell's known centre
(`cell_refs`: normalised range, azimuth). Box numbers, everywhere:

    range/R, azimuth/A, x/R, y/R, l/S, w/S, sin(heading), cos(heading)

(R, A, S = `scales`).

1. *Proposals.* A dense read-out on every memory cell gives class logits (the K-RADAR classes
   + "no object") and a box *relative to the cell's centre* (range, azimuth, x, y as offsets
   from the centre's; size and heading absolute). It is trained with the same matched set loss
   as the decoder (Deformable DETR's two-stage encoder loss).
2. *Queries.* The `n_queries` cells most likely to hold an object become the queries: their
   proposed (range, azimuth) is the query's reference point, their feature its content (plus a
   learned embedding per rank). With `proposals="peaks"` (decision 0219) the queries start
   instead on the strongest local maxima of the radar frame's power, each range row
   standardised by its train statistics, and the dense read-out is optional.
3. *Refinement.* Each transformer decoder layer (self-attention among queries, cross-attention
   to the memory; the reference's embedding added to the query) predicts offsets from the
   current reference; the refined (range, azimuth), detached, is the next layer's reference
   (Deformable DETR's iterative box refinement).

`SetCriterion` is DETR's loss: a Hungarian matching per frame (scipy's linear_sum_assignment on
class probability + L1 cost, the cost matrices of all frames and layers built in one batched
computation), then cross-entropy over all queries (unmatched ones → "no object", down-weighted
by `eos_coef`) and L1 over the matched boxes, summed over the decoder layers (auxiliary
losses) and the dense proposals.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

BOX_DIMS = 8  # range, azimuth, x, y, l, w, sin, cos (normalised)


def _less_row_median(power: Tensor) -> Tensor:
    """(..., h, w) power less each row's median over w: the frame's own noise floor per range
    row (an ordered-statistic CFAR's level; the median ignores the few object bins)."""
    return power - power.median(dim=-1, keepdim=True).values


def frame_power(x: Tensor, power_stats: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """(B, 1, h, w) the power map peaks are found in, from standardised radar frames `x`
    (B, C, h, w). `power_stats` None: channel 0 is the total compensated power (the 5-channel
    input's `power_db`). Else (mean, std) of the per-Doppler power channels (dB), the first
    len(mean) channels: their total, 10 log10 sum_d 10^(P_d / 10), as `power_db` sums over
    Doppler; a single Doppler bin would show only the objects moving at its speed."""
    if power_stats is None:
        return x[:, :1]
    mean, std = power_stats
    k = mean.shape[0]
    db = x[:, :k] * std[:, None, None] + mean[:, None, None]
    scale = math.log(10) / 10
    return torch.logsumexp(db * scale, dim=1, keepdim=True) / scale


def row_stats(power: Tensor) -> Tensor:
    """(2, h): the mean and standard deviation of each range row of `power` (N, h, w) over its
    frames and azimuth bins: the level a peak's row z-score is measured from."""
    p = power.detach().float().transpose(0, 1).reshape(power.shape[1], -1)
    return torch.stack([p.mean(1), p.std(1).clamp_min(1e-6)])


def row_z(power: Tensor, stats: Tensor) -> Tensor:
    """`power` (..., h, w) as z-scores of its range rows against `stats` (2, h), the rows'
    mean and standard deviation (`row_stats`)."""
    return (power - stats[0][:, None]) / stats[1][:, None]


def mlp(d_in: int, d: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU(),
                         nn.Linear(d, d_out))


class DetrHead(nn.Module):
    def __init__(self, level_dims: list[int], level_cells: list[int], n_classes: int,
                 cell_refs: Tensor, azimuth_scale_deg: float,
                 d_model: int = 128, n_queries: int = 24, layers: int = 3, heads: int = 4,
                 ffn: int = 256, dropout: float = 0.0,
                 local: tuple[int, tuple[int, int], Tensor] | None = None,
                 window: int = 3, proposals: str = "cells", peak_score: bool = False,
                 dense: bool = True, peak_floor: str = "train",
                 power_stats: tuple[Tensor, Tensor] | None = None) -> None:
        """`cell_refs` (sum(level_cells), 2): each memory cell's centre as normalised
        (range/R, azimuth/A); `azimuth_scale_deg` = A, so that a reference's x/R, y/R are
        range/R · cos, sin(azimuth) (x and y share the range's scale R).

        `local` = (channels, (h, w), centres (h·w, 2)): a finer feature map, passed as the
        last level, that is not attended to but sampled (bilinearly, a `window` × `window`
        patch of its cells around each query's reference) for the box read-out: sub-cell
        detail where the attended cells are coarse (decision 0193).

        `proposals`: where the queries start. `cells` = the memory cells the dense read-out
        finds most object-like; `peaks` = the `n_queries` strongest local maxima (3 × 3) of
        the local map's power (with `local` = the radar frame: its compensated power, channel 0
        or, with `power_stats`, the per-Doppler channels summed: `frame_power`), each at its
        bin's centre, after standardising each range row by its train mean and
        spread (`set_row_stats`): R⁴ compensation lifts the far noise floor, so raw power
        ranks far noise above near objects; per row it is a CFAR's test (decision 0219).
        `peak_floor`: the level each row is measured from. `train` = the train frames' row
        mean; `frame` = the frame's own row median (an ordered-statistic CFAR), so a weather
        that lifts the whole noise floor (snow: 2.5x) does not lift every peak's score;
        `both` = ranked from the train mean, the query embedding both z-scores (`peak_score`;
        decision 0220).

        `dense`: with peak proposals, whether the cells' dense read-out is computed (and
        returned for the set loss); `cells` proposals always need it."""
        super().__init__()
        if proposals not in ("cells", "peaks"):
            raise ValueError(f"proposals must be 'cells' or 'peaks', not {proposals!r}")
        if proposals == "peaks" and local is None:
            raise ValueError("proposals='peaks' needs a local map to find the peaks in")
        if peak_floor not in ("train", "frame", "both"):
            raise ValueError(f"peak_floor must be 'train', 'frame' or 'both', not {peak_floor!r}")
        self.peak_floor = peak_floor
        self.proposals = proposals
        self.dense = dense or proposals == "cells"
        if len(level_dims) != len(level_cells):
            raise ValueError(f"{len(level_dims)} level widths for {len(level_cells)} levels")
        if tuple(cell_refs.shape) != (sum(level_cells), 2):
            raise ValueError(f"cell_refs has shape {tuple(cell_refs.shape)}, expected "
                             f"({sum(level_cells)}, 2)")
        self.n_classes, self.n_queries = n_classes, n_queries
        self.azimuth_scale_rad = math.radians(azimuth_scale_deg)
        self.register_buffer("cell_refs", cell_refs.float().clone(), persistent=False)
        self.proj = nn.ModuleList(nn.Linear(c, d_model) for c in level_dims)
        self.cell_embed = nn.Parameter(torch.randn(sum(level_cells), d_model) * 0.02)
        self.level_cells = list(level_cells)
        self.ref_embed = mlp(2, d_model, d_model)
        self.memory_norm = nn.LayerNorm(d_model)
        self.dense_class = nn.Linear(d_model, n_classes + 1)
        self.dense_box = mlp(d_model, d_model, BOX_DIMS)
        self.query_proj = nn.Linear(d_model, d_model)
        self.queries = nn.Parameter(torch.randn(n_queries, d_model) * 0.02)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(d_model, heads, ffn, dropout, batch_first=True,
                                       norm_first=True) for _ in range(layers))
        self.out_norm = nn.LayerNorm(d_model)
        self.class_head = nn.Linear(d_model, n_classes + 1)
        self.box_head = mlp(d_model, d_model, BOX_DIMS)
        self.local = None
        if local is not None:
            channels, (h, w), centres = local
            self.local = (int(channels), (int(h), int(w)))
            # the grid_sample coordinates (align_corners) of a reference: ±1 at the first and
            # last cell centres of each axis (bins are evenly spaced in range and azimuth)
            r0, r1 = float(centres[0, 0]), float(centres[(h - 1) * w, 0])
            a0, a1 = float(centres[0, 1]), float(centres[w - 1, 1])
            self.local_map = ((r0, 2 / (r1 - r0) if h > 1 else 0.0),
                              (a0, 2 / (a1 - a0) if w > 1 else 0.0))
            offs = torch.arange(window, dtype=torch.float32) - (window - 1) / 2
            dv, du = torch.meshgrid(offs * (2 / max(h - 1, 1)), offs * (2 / max(w - 1, 1)),
                                    indexing="ij")
            self.register_buffer("window", torch.stack([du.ravel(), dv.ravel()], -1),
                                 persistent=False)                       # (K, 2): (x, y)
            self.local_proj = nn.Sequential(nn.Linear(channels * window * window, d_model),
                                            nn.ReLU(), nn.Linear(d_model, d_model))
            self.register_buffer("local_refs", centres.float().clone(), persistent=False)
            if proposals == "peaks" and power_stats is not None:   # per-Doppler input
                self.register_buffer("power_mean", power_stats[0].float().clone())
                self.register_buffer("power_std", power_stats[1].float().clone())
            if proposals == "peaks":     # saved with the head: the train statistics it used
                self.register_buffer("row_stats", torch.stack([torch.zeros(h), torch.ones(h)]))
                if peak_floor == "both":     # and those of the frame-floor residual
                    self.register_buffer("frame_row_stats",
                                         torch.stack([torch.zeros(h), torch.ones(h)]))
        self.peak_embed = mlp(2 if peak_floor == "both" else 1, d_model, d_model) \
            if proposals == "peaks" and peak_score else None
        for head in (self.dense_box, self.box_head):     # start at the reference
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)

    def sample_local(self, fmap: Tensor, ref: Tensor) -> Tensor:
        """(B, Q, d_model) from the `window` patch of `fmap` (B, C, h, w) around each
        (range, azimuth) reference (B, Q, 2)."""
        (r0, rs), (a0, as_) = self.local_map
        centre = torch.stack([(ref[..., 1] - a0) * as_ - 1, (ref[..., 0] - r0) * rs - 1], -1)
        grid = centre.unsqueeze(2) + self.window                       # (B, Q, K, 2)
        patch = F.grid_sample(fmap, grid, align_corners=True)          # (B, C, Q, K)
        b, c, q, k = patch.shape
        return self.local_proj(patch.permute(0, 2, 1, 3).reshape(b, q, c * k))

    def frame_power(self, fmap: Tensor) -> Tensor:
        """(B, 1, h, w): the power map of the radar frames `fmap` (B, C, h, w) that the
        peaks are found in (`frame_power`)."""
        if not hasattr(self, "power_mean"):
            return frame_power(fmap)
        return frame_power(fmap, (self.power_mean, self.power_std))

    def set_row_stats(self, power: Tensor) -> None:
        """The per-range-row mean and standard deviation of `power` (N, h, w): the train
        frames' `frame_power` (less each frame's row median for the frame floor), which
        `peak_refs` standardises by."""
        power = power.detach().float()
        if self.peak_floor == "both":
            self.frame_row_stats.copy_(row_stats(_less_row_median(power)))
        self.row_stats.copy_(row_stats(_less_row_median(power) if self.peak_floor == "frame"
                                       else power))

    def _standardised(self, power: Tensor) -> Tensor:
        """(B, 1, h, w) power -> its row z-scores, from the train mean or the frame's row
        median (`peak_floor`)."""
        if self.peak_floor == "frame":
            power = _less_row_median(power)
        return row_z(power, self.row_stats)

    def peak_refs(self, fmap: Tensor, with_score: bool = False):
        """(B, Q, 2) normalised (range, azimuth) of the `n_queries` strongest 3 × 3 local
        maxima of `fmap`'s power (`frame_power`), each range row standardised by `row_stats`
        (from the frame's row median with `peak_floor="frame"`),
        strongest first (a map with fewer maxima offers its strongest other bins after
        them)."""
        raw = self.frame_power(fmap.detach())
        power = self._standardised(raw)
        is_peak = power == F.max_pool2d(power, 3, stride=1, padding=1)
        # maxima first, by power; then every other bin, by power (finite: below any maximum)
        lowest = power.amin(dim=(2, 3), keepdim=True)
        span = power.amax(dim=(2, 3), keepdim=True) - lowest + 1.0
        rank = torch.where(is_peak, power - lowest + span, power - lowest).flatten(1)
        pick = rank.topk(min(self.n_queries, rank.shape[1]), dim=1).indices
        if pick.shape[1] < self.n_queries:                   # a map with fewer bins: repeat
            pick = pick.repeat(1, -(-self.n_queries // pick.shape[1]))[:, :self.n_queries]
        if not with_score:
            return self.local_refs[pick]
        z = power.flatten(1).gather(1, pick)     # and the standardised power of each: (B, Q)
        if self.peak_floor == "both":            # (B, Q, 2): from the train and frame floors
            zf = row_z(_less_row_median(raw), self.frame_row_stats)
            return self.local_refs[pick], torch.stack([z, zf.flatten(1).gather(1, pick)], -1)
        return self.local_refs[pick], z.unsqueeze(-1)

    def memory(self, levels: list[Tensor]) -> Tensor:
        cells = [x.shape[1] for x in levels]
        if cells != self.level_cells:
            raise ValueError(f"DetrHead was built for {self.level_cells} memory cells per "
                             f"level, got {cells}")
        mem = torch.cat([p(x) for p, x in zip(self.proj, levels)], dim=1)
        return self.memory_norm(mem + self.cell_embed + self.ref_embed(self.cell_refs))

    def compose(self, ref: Tensor, delta: Tensor) -> Tensor:
        """Box numbers from (range, azimuth) references (..., 2) and read-out offsets (..., 8):
        range, azimuth, x, y relative to the reference's, the rest absolute."""
        rng, az = ref[..., 0], ref[..., 1] * self.azimuth_scale_rad
        base = torch.stack([ref[..., 0], ref[..., 1], rng * torch.cos(az), rng * torch.sin(az)],
                           dim=-1)
        return torch.cat([base + delta[..., :4], delta[..., 4:]], dim=-1)

    def forward(self, levels: list[Tensor]) -> dict:
        """{"layers": [(logits (B, Q, K+1), boxes (B, Q, 8)) after each decoder layer, the
        last last], "dense": (logits (B, N, K+1), boxes (B, N, 8)) of the N memory cells,
        when `self.dense`}."""
        fmap = None
        if self.local is not None:
            (c, (h, w)), local = self.local, levels[-1]
            fmap = local.transpose(1, 2).reshape(local.shape[0], c, h, w)
            levels = levels[:-1]
        mem = self.memory(levels)
        b, n, d = mem.shape
        if self.dense:
            dense_logits = self.dense_class(mem)
            dense_boxes = self.compose(self.cell_refs.expand(b, -1, -1), self.dense_box(mem))
        if self.proposals == "peaks":
            ref, z = self.peak_refs(fmap, with_score=True)
            content = self.query_proj(self.sample_local(fmap, ref)) + self.queries
            if self.peak_embed is not None:
                content = content + self.peak_embed(z)
        else:
            # the most object-like cells; a memory smaller than n_queries offers each cell
            # repeatedly
            repeats = -(-self.n_queries // n)
            objectness = (-dense_logits.detach().log_softmax(-1)[..., -1].exp()).repeat(1, repeats)
            pick = objectness.topk(self.n_queries, dim=1).indices % n                # (B, Q)
            ref = dense_boxes.detach()[..., :2].gather(1, pick.unsqueeze(-1).expand(-1, -1, 2))
            content = self.query_proj(mem.gather(1, pick.unsqueeze(-1).expand(-1, -1, d))) \
                + self.queries
        outs = []
        for layer in self.layers:
            content = layer(content + self.ref_embed(ref), mem)
            h = self.out_norm(content)
            if fmap is not None:
                h = h + self.sample_local(fmap, ref)
            boxes = self.compose(ref, self.box_head(h))
            outs.append((self.class_head(h), boxes))
            ref = boxes[..., :2].detach()
        return {"layers": outs, **({"dense": (dense_logits, dense_boxes)} if self.dense else {})}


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
    """DETR's set loss, summed over the decoder layers (auxiliary losses) and the dense
    proposals (`n_cells` memory cells, matched the same way).

    Targets: a list (one per frame) of (classes (T,), boxes (T, 8)). Per layer: the class
    cross-entropy over all queries (unmatched ones → "no object", weighted `eos_coef`) as a
    weighted mean, plus `w_l1` × the L1 of the matched boxes per target box (range, azimuth,
    x, y weighted `w_pos`, in the matching cost too). The denominators
    depend on the targets only (`normalisers`); under data parallelism the caller passes their
    mean over ranks (DETR all-reduces its box count), so that the gradients averaged over N
    ranks are the gradients of the one-process loss on the whole global batch."""

    def __init__(self, n_classes: int, w_class: float = 1.0, w_l1: float = 5.0,
                 eos_coef: float = 0.1, n_cells: int = 0, w_pos: float = 1.0,
                 class_weights: Tensor | None = None) -> None:
        """`class_weights` (n_classes,): the cross-entropy weight of each object class (1 if
        None); the denominators still count a matched slot as 1 (a fixed scale, so the
        loss stays a function of the batch's targets only)."""
        super().__init__()
        self.n_classes, self.w_class, self.w_l1 = n_classes, w_class, w_l1
        self.n_cells = n_cells
        weight = torch.ones(n_classes + 1)
        if class_weights is not None:
            weight[:-1] = class_weights.float()
        weight[-1] = eos_coef
        self.register_buffer("class_weight", weight)
        # the L1 weight of each box number: `w_pos` on range, azimuth, x, y (in the matching
        # cost and the loss alike), 1 on size and heading
        box_weight = torch.ones(BOX_DIMS)
        box_weight[:4] = w_pos
        self.register_buffer("box_weight", box_weight)

    def _class_total(self, targets: list[tuple[Tensor, Tensor]], slots: int) -> float:
        # in each frame min(slots, T) slots are matched (class weight 1), the rest are
        # "no object" (weight `eos_coef`), whatever the predictions
        eos = float(self.class_weight[-1])
        matched = sum(min(slots, len(cls)) for cls, _ in targets)
        return matched + eos * (slots * len(targets) - matched)

    def normalisers(self, targets: list[tuple[Tensor, Tensor]], n_queries: int) -> Tensor:
        """[total class weight of one layer's queries, number of target boxes, total class
        weight of the dense proposals] of a batch."""
        return torch.tensor([self._class_total(targets, n_queries),
                             float(sum(len(cls) for cls, _ in targets)),
                             self._class_total(targets, self.n_cells)], dtype=torch.float64)

    def _loss(self, outputs: list[tuple[Tensor, Tensor]], targets: list[tuple[Tensor, Tensor]],
              ce_den: float, box_den: float) -> Tensor:
        logits = torch.stack([lg for lg, _ in outputs]).float()   # (L, B, Q, K+1)
        boxes = torch.stack([bx for _, bx in outputs]).float()    # (L, B, Q, 8)
        if bool((self.box_weight != 1).any()):
            boxes = boxes * self.box_weight
            targets = [(c, x.float() * self.box_weight) for c, x in targets]
        n_layers, b, q, k1 = logits.shape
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
                             weight=self.class_weight, reduction="sum") / max(ce_den, 1e-12)
        return self.w_class * ce + self.w_l1 * l1

    def forward(self, outputs: dict, targets: list[tuple[Tensor, Tensor]],
                norm: Tensor | None = None) -> Tensor:
        """`outputs`: DetrHead's {"layers": [...], "dense": (logits, boxes)}."""
        layers = outputs["layers"]
        if norm is None:
            norm = self.normalisers(targets, layers[0][0].shape[1])
        box_den = max(1.0, float(norm[1]))
        loss = self._loss(layers, targets, float(norm[0]), box_den)
        if "dense" in outputs and self.n_cells:
            loss = loss + self._loss([outputs["dense"]], targets, float(norm[2]), box_den)
        return loss

"""Stage 2's radar tokens as the detection head's set predictions (`finetune.encoder:
radar_detections`; decision 0233).

The paper's tokens are 16 cells of the Stage-1 grid; a captioner must find each object in them by
content, and at the demo's scale none learns to (decisions 0214-0232). Here the tokens are the
frozen `detect` head's queries instead, one *statement* per query: its class probabilities
(with no-object), its box numbers (range, azimuth, x, y, l, w, sin/cos heading, normalised as the
head predicts them) and "tent" codes of its range and azimuth, all scaled by its object
probability. The `n` most confident queries are kept, nearest first, as the GT captions list
objects; or, with a rule (`finetune.head_tokens: written`, decision 0236), the detections the
head's caption writes, unscaled, and zeros after them: then the tokens state the caption's
objects one per token, as decision 0232's oracle did. Decision 0232 measured that the demo's Stage 2 copies positions stated one object per
token (val azimuth 2.5 deg with LoRA on every projection); this puts the head's positions (2 deg
on val) in that form. Decision 0233 has the val figures of the variants (sine-cosine features
instead of tent codes, no scaling: the same val loss). With `digits` (`finetune.detection_digits`),
each statement also spells its range and azimuth in the caption's own decimal digits, one-hot per
place (decision 0241): the demo tokenizer writes "53" as "5", "3", and a tent code leaves the LM
to interpolate each digit.

`DetectionTokens` is the frozen encoder + head as one module from standardised radar frames to
tokens, so that Stage 2 caches them like the Stage-1 tokens and the swap test substitutes the
radar input in front of it as for any encoder.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.utils.data import Dataset

from stages.detection.head import (CONFIG_FILE, HEAD_FILE, SCALES, build_head, load_encoder,
                                   memory_levels, power_stats, radar_axes, radar_set, radar_stats,
                                   trainable)

# Range and azimuth are also given as "tent" codes: weights on nodes every RANGE_STEP_M metres and
# AZIMUTH_STEP_DEG degrees, interpolated linearly between the two nearest (sum 1), so a position
# is a blend of two learned directions after the projector, as decision 0232's oracle tokens
# state bins, with the sub-node offset kept.
RANGE_STEP_M, AZIMUTH_STEP_DEG = 4.0, 4.0
RANGE_NODES = int(SCALES["range_m"] // RANGE_STEP_M) + 1                        # 0 .. 80 m
AZIMUTH_NODES = 2 * math.ceil(SCALES["azimuth_deg"] / AZIMUTH_STEP_DEG) + 1     # -56 .. 56 deg
# Decimal places of the digit codes: 0 .. 999, K-RADAR's ranges and azimuths included.
DIGIT_PLACES = 3
DIGIT_DIM = 1 + 10 * DIGIT_PLACES                                               # sign + places


def statements(logits: Tensor, boxes: Tensor, n: int, written: Tensor | None = None,
               rest: bool = False, digits: bool = False) -> Tensor:
    """(B, n, D) tokens from the head's last-layer (logits (B, Q, K+1), boxes (B, Q, 8)), each
    [K+1 class probabilities, 8 box numbers, the range's and the azimuth's tent codes], ordered
    by predicted range (nearest first).

    `written` None: the `n` queries with the highest object probability, each scaled by it: a
    query the head calls no object is a near-zero token, as the oracle's absent objects are
    (decision 0232). `written` (B, Q), the class id each query is written as, -1 for none
    (`DetectionTokens.written`): the written queries first, unscaled, the rest zero, so the
    tokens state exactly the head's caption objects, as the oracle's did (decision 0236); a
    query the truck classifier relabels has its two classes' probabilities swapped. `rest`:
    the slots after the written queries hold the most object-like of the others, scaled by
    their object probability as without `written`, and a last feature flags the written ones
    (1) from them (0). `digits`: the range's and the azimuth's `digit_codes` follow the tent
    codes."""
    prob = logits.float().softmax(-1)
    boxes = boxes.float()
    n = min(n, prob.shape[1])
    rank, order = 1 - prob[..., -1], boxes[..., 0]
    if written is not None:
        chosen = written >= 0
        rank, order = rank + 2 * chosen, order - 2 * chosen            # written ones first
        own = prob[..., :-1].argmax(-1, keepdim=True)
        cls = torch.where(chosen, written, own[..., 0]).unsqueeze(-1)
        swapped = prob.scatter(-1, own, prob.gather(-1, cls))
        prob = swapped.scatter(-1, cls, prob.gather(-1, own))
    top = rank.topk(n, dim=1).indices                                       # (B, n)
    top = top.gather(1, order.gather(1, top).argsort(dim=1))               # nearest first
    p = prob.gather(1, top.unsqueeze(-1).expand(-1, -1, prob.shape[-1]))
    b = boxes.gather(1, top.unsqueeze(-1).expand(-1, -1, boxes.shape[-1]))
    range_m, azimuth_deg = b[..., 0] * SCALES["range_m"], b[..., 1] * SCALES["azimuth_deg"]
    parts = [p, b, tent(range_m / RANGE_STEP_M, RANGE_NODES),
             tent(azimuth_deg / AZIMUTH_STEP_DEG + AZIMUTH_NODES // 2, AZIMUTH_NODES)]
    if digits:
        parts += [digit_codes(range_m), digit_codes(azimuth_deg)]
    stated = torch.cat(parts, -1)
    if written is None:
        return stated * (1 - p[..., -1:])
    flag = chosen.gather(1, top)[..., None].float()
    if not rest:
        return stated * flag
    scale = torch.where(flag > 0, flag, 1 - p[..., -1:])
    return torch.cat([stated * scale, flag], -1)


def tent(position: Tensor, nodes: int) -> Tensor:
    """(..., nodes) weights of `position` (in node units, clamped to [0, nodes - 1]) on its two
    nearest nodes, linear in the distance to each."""
    pos = position.clamp(0, nodes - 1).unsqueeze(-1)
    return (1 - (pos - torch.arange(nodes, device=pos.device)).abs()).clamp(min=0)


def gt_statements(frames: list[dict], fov: tuple[float, float], n: int, rest: bool = False,
                  digits: bool = False) -> Tensor:
    """(N, n, D) each frame's GT objects in the FOV (`fov`: max range m, max |azimuth| deg; the
    frames as ingest writes them) stated as `statements` states the head's written detections:
    nearest first, one-hot classes, the exact boxes. The tokens a perfect head would hand Stage
    2; `finetune.gt_statements` trains on some of them (decision 0242)."""
    from stages.common.frames import fov_objects
    from stages.detection.head import CLASSES, encode_target

    objects = [sorted((o for o in fov_objects(f, *fov) if o["class"] in CLASSES),
                      key=lambda o: o["range_m"])[:n] for f in frames]
    width = max([1] + [len(o) for o in objects])
    logits = torch.full((len(frames), width, len(CLASSES) + 1), -30.0)
    logits[..., -1] = 30.0                                   # empty slots: no object
    boxes = torch.zeros(len(frames), width, 8)
    written = torch.full((len(frames), width), -1, dtype=torch.long)
    for f, frame in enumerate(objects):
        for q, o in enumerate(frame):
            target = encode_target(o)
            cls = int(target[0])
            logits[f, q, cls], logits[f, q, -1] = 30.0, -30.0
            boxes[f, q] = torch.tensor(target[1:])
            written[f, q] = cls
    tokens = statements(logits, boxes, n, written, rest, digits)
    return torch.nn.functional.pad(tokens, (0, 0, 0, n - tokens.shape[1]))


def digit_codes(value: Tensor) -> Tensor:
    """(..., DIGIT_DIM) `value` as a caption writes it, rounded half away from zero: a minus flag,
    then a one-hot decimal digit per place, hundreds first (leading zeros included, so a
    one-digit number says so)."""
    rounded = torch.sign(value) * torch.floor(value.abs() + 0.5)
    magnitude = rounded.abs().clamp(max=10 ** DIGIT_PLACES - 1).long()
    places = [torch.nn.functional.one_hot(magnitude // 10 ** p % 10, 10).to(value.dtype)
              for p in reversed(range(DIGIT_PLACES))]
    return torch.cat([(rounded < 0).to(value.dtype).unsqueeze(-1)] + places, -1)


def token_dim(n_classes: int, digits: bool = False) -> int:
    return n_classes + 1 + 8 + RANGE_NODES + AZIMUTH_NODES + 2 * DIGIT_DIM * digits


class DetectionTokens(nn.Module):
    """Frozen Stage-1 encoder + `detect` head: (B, C, h, w) standardised radar frames ->
    (B, n_tokens, token_dim) statements. With a `rule` (stages.detection.rule.Rule), the
    statements are the detections it writes inside the captions' FOV (`fov`: max range m, max
    |azimuth| deg), as `detect_predict` writes them; `trucks` (detect's truck classifier) and
    `axes` (the frames' bin axes) serve its truck relabelling."""

    def __init__(self, encoder: nn.Module, head: nn.Module, features: str, local: str,
                 n_tokens: int, rule=None, trucks: dict | None = None,
                 axes: tuple | None = None, fov: tuple[float, float] | None = None,
                 rest: bool = False, digits: bool = False) -> None:
        super().__init__()
        self.encoder, self.head = encoder, head
        self.features, self.local, self.n_tokens = features, local, n_tokens
        if rule is not None and fov is None:
            raise ValueError("DetectionTokens: a rule needs the captions' FOV (fov)")
        self.rule, self.trucks, self.axes, self.fov = rule, trucks, axes, fov
        self.rest = rest and rule is not None
        self.digits = digits
        self.requires_grad_(False)
        self.eval()

    @property
    def dim(self) -> int:
        return token_dim(self.head.n_classes, self.digits) + self.rest

    def forward(self, x: Tensor) -> Tensor:
        # `RadarWithElevation` frames carry the elevation maps after the radar channels
        x, elevation = x[:, :self.encoder.in_channels], x[:, self.encoder.in_channels:]
        logits, boxes = self.head(memory_levels(self.encoder, x, self.features,
                                                self.local))["layers"][-1]
        written = (None if self.rule is None
                   else self.written(x, logits, boxes, elevation if elevation.shape[1] else None))
        return statements(logits, boxes, self.n_tokens, written, self.rest, self.digits)

    def written(self, x: Tensor, logits: Tensor, boxes: Tensor, elevation=None) -> Tensor:
        """(B, Q) the class id each query is written as under the rule, -1 for none."""
        from stages.detection.head import CLASSES, query_detections
        from stages.detection.rule import truck_logits

        dets = [[{**d, "query": q} for q, d in enumerate(frame)]
                for frame in query_detections(logits.float(), boxes.float())]
        relabel = self.trucks is not None and self.rule.truck_logit is not None
        if relabel and self.trucks.get("elevation") and elevation is None:
            raise ValueError("detect's truck classifier reads elevation maps: the frames must "
                             "carry them (RadarWithElevation)")
        logit = (truck_logits(self.trucks, dets, self.head.frame_power(x)[:, 0], self.axes,
                              None if elevation is None else elevation.numpy())
                 if relabel else [])
        out = torch.full(logits.shape[:2], -1, dtype=torch.long)
        max_range, max_azimuth = self.fov
        for f, frame in enumerate(self.rule.detections(dets, logit)):
            for d in self.rule.written(frame):
                if d["range_m"] <= max_range and abs(d["azimuth_deg"]) <= max_azimuth:
                    out[f, d["query"]] = CLASSES.index(d["class"])
        return out


def load_head(detect, align, radar):
    """(encoder, head, head config) of a `detect` artifact over its `align` encoder, for the
    geometry of `radar` (a RadarFrames set); a head trained on another align is refused."""
    from safetensors.torch import load_file

    from schemas.detect import DetectConfig

    saved = json.loads(detect.file(CONFIG_FILE).read_text())
    if saved.get("align_key") not in (None, align.key):
        raise ValueError(f"{detect.file(CONFIG_FILE)}: the head was trained on align "
                         f"{saved['align_key'][:12]}, not on this run's {align.key[:12]}")
    cfg = DetectConfig.model_validate(saved["detect"])
    encoder = load_encoder(align.path)
    head = build_head(cfg, encoder, tuple(radar.frame_shape[1:]), radar_axes(radar),
                      power_stats(radar_stats(align.path)))
    trainable(cfg, encoder, head).load_state_dict(load_file(str(detect.file(HEAD_FILE))))
    return encoder, head, cfg


def detection_tokens(detect, align, project_dir: Path, frame_ids: list[str],
                     n_tokens: int, rule=None, fov: tuple[float, float] | None = None,
                     rest: bool = False, digits: bool = False):
    """(DetectionTokens, the radar frames of `frame_ids` standardised as the head was trained);
    with a `rule`, the tokens state what it writes (`DetectionTokens`)."""
    radar = radar_set(Path(project_dir), frame_ids, radar_stats(align.path))
    encoder, head, cfg = load_head(detect, align, radar)
    trucks = json.loads(detect.file(CONFIG_FILE).read_text()).get("truck_classifier")
    tokens = DetectionTokens(encoder, head, cfg.features, cfg.local, n_tokens, rule, trucks,
                             radar_axes(radar), fov, rest, digits)
    if rule is not None and (trucks or {}).get("elevation"):
        radar = RadarWithElevation(radar, Path(project_dir), frame_ids)
    return tokens, radar


class RadarWithElevation(Dataset):
    """The radar frames (C, R, A) with their elevation maps (M, R, A) after them, (C + M, R, A):
    what `DetectionTokens` reads when the truck classifier reads elevation (decision 0253)."""

    def __init__(self, radar, project_dir: Path, frame_ids: list[str]) -> None:
        from stages.detection.head import elevation_set

        self.radar, self.elevation = radar, elevation_set(project_dir, frame_ids)

    def __len__(self) -> int:
        return len(self.radar)

    def __getitem__(self, index: int) -> Tensor:
        return torch.cat([self.radar[index], self.elevation[index]])


def encode_detections(inputs, frame_ids: list[str], n_tokens: int, cache: Path, rule=None,
                      fov: tuple[float, float] | None = None, rest: bool = False,
                      digits: bool = False) -> Path:
    """The statement tokens (N, n_tokens, D) of `frame_ids` (`inputs`: the stage's artifacts,
    with `detect`, `align` and `project`), computed once into `cache` (fp32: the head was
    trained in it)."""
    from stages.vlm.features import cached_tokens

    return cached_tokens(cache, lambda: detection_tokens(inputs["detect"], inputs["align"],
                                                         inputs["project"].path, frame_ids,
                                                         n_tokens, rule, fov, rest, digits),
                         "reading the detection head")

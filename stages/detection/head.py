"""The set-prediction head's pieces that the `detect` (training) and `detect_predict` stages
share: targets, the encoder memory the head reads, building and loading the head, and turning
its queries into detections (docs/detection.md)."""
from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path

from stages.common.frames import fov_objects
from stages.common.progress import track
from stages.detection.metrics import KRADAR_REGION

CLASSES = ("Sedan", "Bus or Truck", "Motorcycle", "Bicycle", "Bicycle Group", "Pedestrian",
           "Pedestrian Group")                       # K-RADAR class names; index = class id
SCALES = {"range_m": 80.0, "azimuth_deg": 53.0, "size_m": 5.0}
OBJECT_KEYS = ("class", "x", "y", "l", "w", "heading_deg", "range_m", "azimuth_deg")
HEAD_FILE = "head.safetensors"
CONFIG_FILE = "config.json"


# ----------------------------------------------------------------------------- targets
def target_objects(rec: dict, captions) -> list[dict]:
    """A frame's training targets: objects in the captions' FOV (`captions`: the
    CaptionsConfig) or K-RADAR's region."""
    fov = {id(o) for o in fov_objects(rec, captions.max_range_m, captions.max_abs_azimuth_deg)}
    return [o for o in rec.get("objects", [])
            if id(o) in fov or bool(KRADAR_REGION.contains(o["x"], o["y"]))]


def encode_target(o: dict) -> list[float]:
    """[class id, 8 normalised box numbers] of one object (see stages.nn.detr_head)."""
    r, a, s = SCALES["range_m"], SCALES["azimuth_deg"], SCALES["size_m"]
    h = math.radians(float(o["heading_deg"]))
    return [float(CLASSES.index(o["class"])), o["range_m"] / r, o["azimuth_deg"] / a,
            o["x"] / r, o["y"] / r, o["l"] / s, o["w"] / s, math.sin(h), math.cos(h)]


def check_objects(frames: list[dict]) -> None:
    """Every labelled object has the box numbers and a known class; else a ValueError naming
    the frame and object."""
    for rec in frames:
        for j, o in enumerate(rec.get("objects", [])):
            missing = [k for k in OBJECT_KEYS if k not in o]
            if missing or o["class"] not in CLASSES:
                raise ValueError(f"ingest frames.jsonl: frame {rec['frame_id']} objects[{j}]: "
                                 + (f"lacks {', '.join(missing)}" if missing
                                    else f"unknown class {o['class']!r}"))


def radar_frame_ids(project) -> set[str]:
    """The frame ids the project artifact's (visible) sequence partitions hold radar for."""
    import zarr

    available: set[str] = set()
    for seq in project.parts:
        group = zarr.open_group(str(project.part(seq) / "radar.zarr"), mode="r")
        available.update(str(x) for x in group["frame_id"][:])
    return available


# ----------------------------------------------------------------------------- model pieces
def memory_levels(encoder, x, features: str) -> list:
    """The encoder features the head reads, as a list of (B, cells, channels) levels."""
    if features == "tokens":
        return [encoder(x)]
    b = encoder.backbone
    l2 = encoder.pos_embed(b.layer2(b.layer1(b.stem(x))))
    l3 = b.layer3(l2)
    l4 = b.layer4(l3)
    return [m.flatten(2).transpose(1, 2) for m in ((l4,) if features == "map" else (l2, l3, l4))]


def load_encoder(align_dir: Path):
    from stages.training.checkpoint import load_align

    encoder, _, _ = load_align(Path(align_dir))
    return encoder


def build_head(cfg, encoder, input_shape: tuple[int, int]):
    """A fresh `DetrHead` for `cfg` (a DetectConfig) over `encoder`'s memory at `input_shape`."""
    import torch

    from stages.nn.detr_head import DetrHead

    with torch.no_grad():
        levels = memory_levels(encoder.eval(), torch.zeros(1, encoder.in_channels, *input_shape),
                               cfg.features)
    return DetrHead([x.shape[2] for x in levels], [x.shape[1] for x in levels], len(CLASSES),
                    d_model=cfg.d_model, n_queries=cfg.n_queries, layers=cfg.layers,
                    heads=cfg.heads, ffn=cfg.ffn, dropout=cfg.dropout)


def trainable(cfg, encoder, head):
    """The module whose state the head's checkpoints and `head.safetensors` hold: the head,
    with the encoder when it is fine-tuned (`detect.finetune_encoder`)."""
    from collections import OrderedDict

    from torch import nn

    if cfg.finetune_encoder:
        return nn.Sequential(OrderedDict(encoder=encoder, head=head))
    return nn.Sequential(OrderedDict(head=head))


def radar_stats(align_dir: Path) -> dict:
    """The radar standardisation the encoder was trained with (align's config.json)."""
    import json

    align_cfg = json.loads((Path(align_dir) / "config.json").read_text())
    return {"channel": align_cfg["channels"], **align_cfg["stats"]}


def radar_set(project_dir: Path, frame_ids: list[str], stats: dict):
    from stages.training.data import RadarFrames

    return RadarFrames(Path(project_dir), frame_ids, stats)


def cached_memory(encoder, radar, features: str, batch_size: int, label: str) -> list:
    """Frozen-encoder features of every frame of `radar`, one tensor per level."""
    import torch
    from torch.utils.data import DataLoader

    encoder.eval()
    parts: list[list] = []
    with torch.no_grad():
        for x in track(DataLoader(radar, batch_size=batch_size), f"detect features {label}",
                       total=math.ceil(len(radar) / batch_size)):
            parts.append(memory_levels(encoder, x, features))
    return [torch.cat([p[i] for p in parts]) for i in range(len(parts[0]))] if parts else []


class Memory:
    """Encoder features by frame index of one split's radar frames: from a frozen cache
    (computed once, on first use), or computed per batch (a fine-tuned encoder)."""

    def __init__(self, radar, encoder, features: str, batch_size: int, frozen: bool,
                 label: str) -> None:
        self.radar, self.encoder, self.features = radar, encoder, features
        self.label, self.batch_size, self.frozen = label, max(batch_size, 64), frozen
        self._cache: list | None = None

    def __len__(self) -> int:
        return len(self.radar)

    def prepare(self) -> None:
        if self.frozen and self._cache is None:
            self._cache = cached_memory(self.encoder, self.radar, self.features,
                                        self.batch_size, self.label)

    def __call__(self, idx: list[int]) -> list:
        import torch

        if self.frozen:
            self.prepare()
            return [level[idx] for level in self._cache]
        x = torch.stack([self.radar[i] for i in idx])
        return memory_levels(self.encoder, x, self.features)


@contextmanager
def one_thread():
    """One intra-op thread: on the shared 2-core machine torch's two threads wait on each
    other when the other core is busy: a demo decoder step took 1,276 vs 177 ms (load 6), the
    stride-8 feature pass 972 vs 313 ms per 64 frames (load 3) (decision 0192). torchrun
    workers already run with OMP_NUM_THREADS=1."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# ----------------------------------------------------------------------------- prediction
def predict(head, memory: Memory, batch_size: int) -> list[list[dict]]:
    """Every query of every frame: {class, score, box numbers in metres/degrees}."""
    import torch

    head.eval()
    memory.encoder.eval()
    r, a, s = SCALES["range_m"], SCALES["azimuth_deg"], SCALES["size_m"]
    out = []
    with torch.no_grad():
        for start in range(0, len(memory), batch_size):
            idx = list(range(start, min(start + batch_size, len(memory))))
            logits, boxes = head(memory(idx))[-1]
            prob = logits.softmax(-1)[..., :-1]
            score, cls = prob.max(-1)
            for sc, cl, bx in zip(score.tolist(), cls.tolist(), boxes.tolist()):
                out.append([{"class": CLASSES[c], "score": round(p, 4),
                             "range_m": round(b[0] * r, 3), "azimuth_deg": round(b[1] * a, 3),
                             "x": round(b[2] * r, 3), "y": round(b[3] * r, 3),
                             "l": round(max(b[4] * s, 0.1), 3), "w": round(max(b[5] * s, 0.1), 3),
                             "heading_deg": round(math.degrees(math.atan2(b[6], b[7])), 2)}
                            for p, c, b in zip(sc, cl, bx)])
    return out


def caption_text(dets: list[dict], threshold: float, captions) -> str:
    """The JSON caption of the detections at or above `threshold`, built as GT captions are
    (`captions`: the CaptionsConfig)."""
    from stages.captioning import render

    count, objs = render.select([d for d in dets if d["score"] >= threshold],
                                top_k=captions.top_k, max_range_m=captions.max_range_m,
                                max_abs_azimuth_deg=captions.max_abs_azimuth_deg)
    return render.json_caption(count, objs, with_count=captions.json_count)

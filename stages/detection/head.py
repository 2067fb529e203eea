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


def visible_targets(targets: list, z, axes: tuple, min_z: float) -> tuple[list, int]:
    """(`targets` without the objects the radar frame does not show, how many were dropped).

    `targets`: per frame (class ids, normalised boxes) as `target_tensors` gives them; `z`:
    (N, h, w) the frames' power as row z-scores against the train rows (`row_stats`: the peaks'
    default floor); `axes`: the bins' (range_m, azimuth_deg). An object is shown when the
    strongest z of the 3 x 3 bins at its range and azimuth reaches `min_z`: the nuScenes
    practice of training on boxes the sensor has returns from (decision 0221). Captions and
    scores still hold every object."""
    import numpy as np
    import torch

    r_axis, a_axis = (torch.as_tensor(np.asarray(a), dtype=torch.float32) for a in axes)
    peak = torch.nn.functional.max_pool2d(z[:, None].float(), 3, stride=1, padding=1)[:, 0]
    kept, dropped = [], 0
    for i, (cls, box) in enumerate(targets):
        ri = (box[:, :1] * SCALES["range_m"] - r_axis).abs().argmin(1)
        ai = (box[:, 1:2] * SCALES["azimuth_deg"] - a_axis).abs().argmin(1)
        shown = peak[i, ri, ai] >= min_z
        dropped += int((~shown).sum())
        kept.append((cls[shown], box[shown]))
    return kept, dropped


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
def memory_maps(encoder, x, features: str, local: str = "none") -> list:
    """The encoder features the head reads: (B, C, h, w) maps, or (B, T, C) pooled tokens;
    with `local` (stem: conv1's stride-2 map, layer1: stride 4, input: the frame) that map
    last."""
    b = encoder.backbone
    c1 = b.relu(b.bn1(b.conv1(x)))
    l1 = b.layer1(b.maxpool(c1))
    extra = {"none": [], "stem": [c1], "layer1": [l1], "input": [x]}[local]
    if features == "tokens":
        return [encoder(x)] + extra
    l2 = encoder.pos_embed(b.layer2(l1))
    l3 = b.layer3(l2)
    l4 = b.layer4(l3)
    return {"map": [l4], "pyramid": [l2, l3, l4], "fine": [l1, l2, l3, l4]}[features] + extra


def memory_levels(encoder, x, features: str, local: str = "none") -> list:
    """The encoder features the head reads, as a list of (B, cells, channels) levels."""
    return [m if m.ndim == 3 else m.flatten(2).transpose(1, 2)
            for m in memory_maps(encoder, x, features, local)]


def radar_axes(radar) -> tuple:
    """(range_m, azimuth_deg) of the bins of a `RadarFrames` set (its first partition's
    radar.zarr coordinates, as `project` writes them)."""
    import numpy as np

    from stages.kradar.zarr_io import open_group

    path = radar._path(radar._loc[0][0]) if len(radar) else None
    group = open_group(path) if path is not None else {}
    if "range_m" not in group or "azimuth_deg" not in group:
        raise ValueError(f"{path}: no range_m / azimuth_deg coordinate arrays (the detection "
                         f"head places its reference points with them; re-run `project`)")
    return (np.asarray(group["range_m"][:], np.float64),
            np.asarray(group["azimuth_deg"][:], np.float64))


def cell_refs(shapes: list[tuple[int, int]], axes: tuple, input_shape: tuple[int, int]):
    """(sum h·w, 2) normalised (range/R, azimuth/A) centres of the cells of (h, w) maps that
    cover an `input_shape` (range, azimuth) grid with bin coordinates `axes`, row-major."""
    import numpy as np
    import torch

    rows = []
    for h, w in shapes:
        r_idx = (np.arange(h) + 0.5) * input_shape[0] / h - 0.5
        a_idx = (np.arange(w) + 0.5) * input_shape[1] / w - 0.5
        r = np.interp(r_idx, np.arange(len(axes[0])), axes[0]) / SCALES["range_m"]
        a = np.interp(a_idx, np.arange(len(axes[1])), axes[1]) / SCALES["azimuth_deg"]
        rr, aa = np.meshgrid(r, a, indexing="ij")
        rows.append(np.stack([rr.ravel(), aa.ravel()], axis=1))
    return torch.from_numpy(np.concatenate(rows).astype(np.float32))


def load_encoder(align_dir: Path):
    from stages.training.checkpoint import load_align

    encoder, _, _ = load_align(Path(align_dir))
    return encoder


def trains_dense(cfg) -> bool:
    """Whether the cells' dense read-out is computed and trained (`cfg`: a DetectConfig):
    always with `cells` proposals (it places the queries), with peaks only under
    `dense_loss`."""
    return cfg.proposals == "cells" or cfg.dense_loss


def build_head(cfg, encoder, input_shape: tuple[int, int], axes: tuple,
               power: tuple | None = None):
    """A fresh `DetrHead` for `cfg` (a DetectConfig) over `encoder`'s memory at `input_shape`,
    whose bins have coordinates `axes` = (range_m, azimuth_deg) (`radar_axes`); `power`: the
    input's `power_stats`."""
    import torch

    from stages.nn.detr_head import DetrHead

    if (len(axes[0]), len(axes[1])) != tuple(input_shape):
        raise ValueError(f"radar axes have {len(axes[0])} x {len(axes[1])} bins, the frames "
                         f"{tuple(input_shape)}")
    with torch.no_grad():
        maps = memory_maps(encoder.eval(), torch.zeros(1, encoder.in_channels, *input_shape),
                           cfg.features, cfg.local)
    local = None
    if cfg.local != "none":
        fmap, maps = maps[-1], maps[:-1]
        local = (fmap.shape[1], tuple(fmap.shape[2:]),
                 cell_refs([tuple(fmap.shape[2:])], axes, input_shape))
    # a pooled token sits at its grid cell's centre (the grid pool), else the map's centre
    grid = getattr(encoder.pool, "grid", (1, 1))
    shapes = [tuple(m.shape[2:]) if m.ndim == 4 else grid for m in maps]
    refs = cell_refs(shapes, axes, input_shape)
    if len(refs) != sum(m.shape[1] if m.ndim == 3 else m.shape[2] * m.shape[3] for m in maps):
        refs = refs.mean(0, keepdim=True).expand(maps[0].shape[1], 2)
    levels = [m if m.ndim == 3 else m.flatten(2).transpose(1, 2) for m in maps]
    return DetrHead([x.shape[2] for x in levels], [x.shape[1] for x in levels], len(CLASSES),
                    refs, SCALES["azimuth_deg"], d_model=cfg.d_model, n_queries=cfg.n_queries,
                    layers=cfg.layers, heads=cfg.heads, ffn=cfg.ffn, dropout=cfg.dropout,
                    local=local, window=cfg.window, proposals=cfg.proposals,
                    peak_score=cfg.peak_score, dense=trains_dense(cfg),
                    peak_floor=cfg.peak_floor, power_stats=power)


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


def power_stats(stats: dict):
    """(mean, std) tensors of the per-Doppler power channels (`power_db_dNN`, the leading
    ones) as the frames were standardised with, which `frame_power` sums the Doppler bins by;
    None for any other input, whose channel 0 is its power (`power_db` of the 5-channel one)."""
    import torch

    names = list(stats["channel"])
    k = 0
    while k < len(names) and names[k].startswith("power_db_d"):
        k += 1
    if not k:
        return None
    std = torch.tensor(stats["std"][:k], dtype=torch.float32)
    return (torch.tensor(stats["mean"][:k], dtype=torch.float32),
            torch.where(std > 1e-12, std, torch.ones_like(std)))   # as RadarFrames divides


def power_db_per_unit(stats: dict) -> float:
    """The dB of one unit of `frame_power`'s map: 1 for the per-Doppler channels' total (dB
    itself); for any other input, the standard deviation its channel 0 (`power_db`) was
    standardised by."""
    if power_stats(stats) is not None:
        return 1.0
    std = float(stats["std"][0])
    return std if std > 1e-12 else 1.0      # as RadarFrames divides


def radar_set(project_dir: Path, frame_ids: list[str], stats: dict):
    from stages.training.data import RadarFrames

    return RadarFrames(Path(project_dir), frame_ids, stats)


def elevation_set(project_dir: Path, frame_ids: list[str]):
    """The frames' elevation maps (`project.elevation_maps`; decision 0253), by frame index; a
    project whose partitions do not hold them is refused with the fix (the truck classifier that
    asks for them was fitted on them)."""
    from stages.kradar.zarr_io import STORE_NAME, open_group
    from stages.training.data import ElevationMaps, seq_of

    for seq in sorted({seq_of(f) for f in frame_ids}):
        part = Path(project_dir) / "parts" / seq / STORE_NAME
        if part.is_dir() and "elevation" not in open_group(part):
            raise ValueError(f"detect's truck classifier reads elevation maps, which {part} "
                             f"does not hold: set project.elevation_maps: true, as when detect "
                             f"ran")
    return ElevationMaps(Path(project_dir), frame_ids)


def cached_memory(encoder, radar, features: str, batch_size: int, label: str,
                  local: str = "none") -> list:
    """Frozen-encoder features of every frame of `radar`, one tensor per level."""
    import torch
    from torch.utils.data import DataLoader

    encoder.eval()
    parts: list[list] = []
    with torch.no_grad():
        for x in track(DataLoader(radar, batch_size=batch_size), f"detect features {label}",
                       total=math.ceil(len(radar) / batch_size)):
            parts.append(memory_levels(encoder, x, features, local))
    return [torch.cat([p[i] for p in parts]) for i in range(len(parts[0]))] if parts else []


class Memory:
    """Encoder features by frame index of one split's radar frames: from a frozen cache
    (computed once, on first use), or computed per batch (a fine-tuned encoder)."""

    def __init__(self, radar, encoder, features: str, batch_size: int, frozen: bool,
                 label: str, local: str = "none") -> None:
        self.radar, self.encoder, self.features, self.local = radar, encoder, features, local
        self.label, self.batch_size, self.frozen = label, max(batch_size, 64), frozen
        self._cache: list | None = None

    def __len__(self) -> int:
        return len(self.radar)

    def prepare(self) -> None:
        if self.frozen and self._cache is None:
            self._cache = cached_memory(self.encoder, self.radar, self.features,
                                        self.batch_size, self.label, self.local)

    def radar_power(self, power, chunk: int = 256):
        """(N, h, w): `power` ((B, C, h, w) standardised frames -> (B, 1, h, w), such as
        `frame_power`) of every frame's radar input, from the feature cache when it holds the
        frames (`local: input`), else read afresh; `chunk` frames at a time."""
        import torch

        h, w = self.radar.frame_shape[1:]
        if self.frozen and self.local == "input":
            self.prepare()
            cells = self._cache[-1]                                   # (N, h·w, C)

            def frames(lo, hi):
                return cells[lo:hi].transpose(1, 2).reshape(hi - lo, cells.shape[2], h, w)
        else:
            def frames(lo, hi):
                return torch.stack([self.radar[i] for i in range(lo, hi)])
        n = len(self.radar)
        parts = [power(frames(lo, min(lo + chunk, n)))[:, 0] for lo in range(0, n, chunk)]
        return torch.cat(parts) if parts else torch.zeros(0, h, w)

    def __call__(self, idx: list[int]) -> list:
        import torch

        if self.frozen:
            self.prepare()
            return [level[idx] for level in self._cache]
        x = torch.stack([self.radar[i] for i in idx])
        return memory_levels(self.encoder, x, self.features, self.local)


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
    out = []
    with torch.no_grad():
        for start in range(0, len(memory), batch_size):
            idx = list(range(start, min(start + batch_size, len(memory))))
            out += query_detections(*head(memory(idx))["layers"][-1])
    return out


def query_detections(logits, boxes) -> list[list[dict]]:
    """Per frame, every query of the head's output (logits (B, Q, K+1), boxes (B, Q, 8)) as a
    detection, in query order: {class, score, box numbers in metres/degrees}."""
    r, a, s = SCALES["range_m"], SCALES["azimuth_deg"], SCALES["size_m"]
    score, cls = logits.softmax(-1)[..., :-1].max(-1)
    return [[{"class": CLASSES[c], "score": round(p, 4),
              "range_m": round(b[0] * r, 3), "azimuth_deg": round(b[1] * a, 3),
              "x": round(b[2] * r, 3), "y": round(b[3] * r, 3),
              "l": round(max(b[4] * s, 0.1), 3), "w": round(max(b[5] * s, 0.1), 3),
              "heading_deg": round(math.degrees(math.atan2(b[6], b[7])), 2)}
             for p, c, b in zip(sc, cl, bx)]
            for sc, cl, bx in zip(score.tolist(), cls.tolist(), boxes.tolist())]


def suppress(dets: list[dict], radius_m: float) -> list[dict]:
    """`dets` without those whose BEV centre lies within `radius_m` of a higher-scoring
    detection of their class (greedy, in descending score; ties keep the earlier one)."""
    kept: list[dict] = []
    for d in sorted(dets, key=lambda d: -d["score"]):
        if all(k["class"] != d["class"]
               or math.hypot(k["x"] - d["x"], k["y"] - d["y"]) > radius_m for k in kept):
            kept.append(d)
    return kept


def caption_text(dets: list[dict], threshold: float, captions) -> str:
    """The JSON caption of the detections at or above `threshold`, built as GT captions are
    (`captions`: the CaptionsConfig)."""
    from stages.captioning import render

    count, objs = render.select([d for d in dets if d["score"] >= threshold],
                                top_k=captions.top_k, max_range_m=captions.max_range_m,
                                max_abs_azimuth_deg=captions.max_abs_azimuth_deg)
    return render.json_caption(count, objs, with_count=captions.json_count)

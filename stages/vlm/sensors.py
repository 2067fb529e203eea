"""The captioner's sensor inputs, shared by `finetune` (training) and `decode` (inference): the
frozen Stage 1 radar encoder's tokens (computed once into a cache), camera records of the
frame index, and the device to run on."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact


def device():
    """The first GPU when there is one (paper profile), else the CPU. Under torchrun each rank
    takes the GPU of its LOCAL_RANK."""
    import os

    import torch

    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def encode_radar(inputs: Mapping[str, Artifact], frame_ids: list[str], cache: Path,
                 precision: str = "float32") -> Path:
    """Frozen Stage 1 encoder tokens (N, T, 512) for `frame_ids`, computed once into `cache`
    (in `precision`: the cache lies in the stage's scratch, whose key holds the precision)."""
    from stages.vlm.features import cached_tokens

    return cached_tokens(cache, lambda: radar_encoder_and_frames(inputs, frame_ids),
                         "encoding radar", precision)


def radar_encoder_and_frames(inputs: Mapping[str, Artifact], frame_ids: list[str]):
    """The frozen Stage 1 encoder (eval mode) and the standardised radar inputs of `frame_ids`."""
    from stages.training.checkpoint import load_align
    from stages.training.data import RadarFrames, load_stats

    encoder, _, _ = load_align(inputs["align"].path)
    encoder.requires_grad_(False)
    encoder.eval()
    project = inputs["project"]
    return encoder, RadarFrames(project.path, frame_ids, load_stats(project.file("stats.json")))


def camera_records(ingest: Artifact, frame_ids: list[str]) -> list[dict]:
    """ingest's frames.jsonl records (for their camera file) in `frame_ids` order."""
    from stages.common.frames import read_frames

    found = {rec["frame_id"]: {"frame_id": rec["frame_id"],
                               "files": {"camera": rec["files"]["camera"]}}
             for rec in read_frames(ingest)}
    missing = [fid for fid in frame_ids if fid not in found]
    if missing:
        raise ValueError(f"{ingest.file('frames.jsonl')}: no camera record for frame "
                         f"{missing[0]!r}")
    return [found[fid] for fid in frame_ids]

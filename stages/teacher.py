"""`teacher` stage: frozen SigLIP patch tokens of the front camera, pooled to the radar grid.

Partitioned per sequence (docs/architecture.md). For every frame of `cfg.splits`, the left half
of the stereo PNG is preprocessed as SigLIP's image processor does (bicubic resize to the
model's square image size, rescale 1/255, normalise with mean = std = 0.5), run through a frozen
`SiglipVisionModel`, and its patch tokens (`last_hidden_state`, after the post-layernorm) are
laid back on their patch grid and adaptively average-pooled to `cfg.grid`: 14×14 patches → 4×4 =
16 tokens for the average-pool encoder, 8×4 = 32 for the cross-attention one. Each sequence is
written to `parts/<seq>/teacher.zarr` (array `tokens` (frame, token, dim) float32, `frame_id`).
Computed once and cached by the store, never per epoch.

The model is `cfg.model_path` (a pretrained SigLIP, paper profile); else, in the demo, the vision
tower that the `siglip_prior` stage trained (its input artifact's `vision/`); else a randomly
initialised tower of size `cfg.demo`.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.teacher import TeacherConfig
from stages.common.progress import track
from stages.common.frames import read_frames, sensor_fault
from stages.kradar.fingerprint import root_relative
from stages.vlm.siglip import pooled_tokens, preprocess
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `teacher` reads (stages/common/inputs.py); `teacher.splits`; the
    demo SigLIP stand-in unless `teacher.model_path`."""
    ingest: Annotated[Artifact, Reads("train", "val", "test")]
    siglip_prior: NotRequired[Artifact]

FRAME_CHUNK = 64  # frames per Zarr chunk: one writer (this partition) per chunk


def _frames_by_seq(cfg: TeacherConfig, inputs: Inputs) -> dict[str, list[dict]]:
    by_seq: dict[str, list[dict]] = {}
    for rec in read_frames(inputs["ingest"]):
        if rec["split"] in cfg.splits:
            by_seq.setdefault(str(rec["seq"]), []).append(rec)
    return by_seq


def _file_stamp(path: str | Path) -> list:
    try:
        st = os.stat(path)
    except OSError:
        return [str(path), None, None]   # missing: the run will fail with a clear message
    return [str(path), st.st_size, st.st_mtime_ns]


@functools.lru_cache(maxsize=4)
def _model_dir_stamp(model_path: str) -> tuple:
    files = sorted(p for p in Path(model_path).rglob("*") if p.is_file())
    return tuple(tuple(_file_stamp(p)) for p in files)


def partitions(cfg: TeacherConfig, inputs: Inputs) -> dict[str, str]:
    """Sequence → digest of its frames' camera files (root-relative path and content), the
    teacher config and the model directory's files, so a retouched image or checkpoint
    recomputes its partitions and a re-simulated or moved tree does not."""
    from stages.kradar.fingerprint import content_identity, root_relative

    model = _model_dir_stamp(cfg.model_path) if cfg.model_path else None
    if _prior_dir(cfg, inputs):
        model = inputs["siglip_prior"].key  # an artifact key names its content
    out = {}
    for seq, frames in _frames_by_seq(cfg, inputs).items():
        h = hashlib.sha256()
        h.update(json.dumps({"config": cfg.model_dump(mode="json"), "model": model}).encode())
        for rec in frames:
            camera = rec["files"]["camera"]
            h.update(json.dumps([rec["frame_id"], root_relative(camera),
                                 content_identity(camera)]).encode())
        out[seq] = h.hexdigest()
    return out


def _prior_dir(cfg: TeacherConfig, inputs: Inputs) -> str | None:
    """The demo's trained vision tower (`siglip_prior` input), unless a model path is set."""
    art = inputs.get("siglip_prior")
    return str(art.file("vision")) if art is not None and not cfg.model_path else None


@functools.lru_cache(maxsize=2)
def load_model(cfg_json: str, prior_dir: str | None = None):
    """The frozen SigLIP vision tower (eval mode) for a teacher config (as JSON, for caching
    across partitions in one process); `prior_dir` is siglip_prior's `vision/` directory."""
    import torch
    from transformers import SiglipVisionConfig, SiglipVisionModel

    cfg = TeacherConfig.model_validate_json(cfg_json)
    if cfg.model_path or prior_dir:
        path = Path(cfg.model_path or prior_dir)
        if not (path / "config.json").exists():
            where = "teacher.model_path" if cfg.model_path else "siglip_prior artifact"
            raise FileNotFoundError(f"{where} {path}: no config.json (expected a "
                                    f"local SigLIP directory, e.g. google/siglip-base-patch16-224)")
        model = SiglipVisionModel.from_pretrained(str(path), local_files_only=True,
                                                  torch_dtype=torch.float32)
    else:
        torch.manual_seed(cfg.seed)
        d = cfg.demo
        config = SiglipVisionConfig(image_size=d.image_size, patch_size=d.patch_size,
                                    hidden_size=d.hidden_size,
                                    intermediate_size=d.intermediate_size,
                                    num_hidden_layers=d.num_hidden_layers,
                                    num_attention_heads=d.num_attention_heads)
        model = SiglipVisionModel(config)
    model.eval().requires_grad_(False)
    return model


def run_partition(cfg: TeacherConfig, inputs: Inputs, name: str, out: Path,
                  scratch: Path) -> dict:
    import numpy as np
    import torch
    import zarr

    frames = _frames_by_seq(cfg, inputs).get(name)
    if not frames:
        raise KeyError(f"teacher: sequence {name!r} has no frames in splits {cfg.splits}")
    prior = _prior_dir(cfg, inputs)
    model = load_model(cfg.model_dump_json(), prior)
    size = model.config.image_size
    dim = model.config.hidden_size
    grid = (int(cfg.grid[0]), int(cfg.grid[1]))
    n_tok = grid[0] * grid[1]

    group = zarr.open_group(str(Path(out) / "teacher.zarr"), mode="w")
    tokens = group.create_array(
        "tokens", shape=(len(frames), n_tok, dim), chunks=(FRAME_CHUNK, n_tok, dim),
        dtype="float32", dimension_names=["frame", "token", "dim"],
        compressors=zarr.codecs.ZstdCodec(level=3), config={"write_empty_chunks": True},
        attributes={"coordinates": "frame_id", "grid": list(grid),
                    "teacher": cfg.model_path or ("siglip_prior" if prior else "demo")})
    ids = group.create_array("frame_id", shape=(len(frames),), dtype=str,
                             dimension_names=["frame"])
    ids[:] = np.array([rec["frame_id"] for rec in frames])

    # A sequence's pooled tokens are small (600 frames × 16 × 768 float32 = 29 MB): gather them
    # and write once, so each Zarr chunk is written exactly once, by this partition only.
    step = max(1, cfg.batch_size)
    batches = [range(i, min(i + step, len(frames))) for i in range(0, len(frames), step)]
    # A camera image ingest flagged or PIL cannot decode gets NaN tokens and is listed in
    # outputs.bad_frames; align masks it (stages.training.data.bad_frames, decision 0160).
    buffer = np.full((len(frames), n_tok, dim), np.nan, np.float32)
    bad = []
    for batch in track(batches, f"teacher seq {name}"):
        good, pixels = [], []
        for i in batch:
            camera = frames[i]["files"]["camera"]
            reason = sensor_fault(frames[i], "camera")
            if reason is None:
                try:
                    pixels.append(preprocess(camera, size))
                    good.append(i)
                    continue
                except OSError as e:
                    reason = str(e)
            bad.append({"frame_id": frames[i]["frame_id"], "file": root_relative(camera),
                        "reason": reason})
        if good:
            buffer[good] = pooled_tokens(model, torch.from_numpy(np.stack(pixels)), grid).numpy()
    tokens[:] = buffer
    if bad:
        print(f"teacher: sequence {name}: {len(bad)} camera image(s) unusable, tokens NaN: "
              + "; ".join(f"{b['frame_id']}: {b['reason']}" for b in bad[:3]), file=sys.stderr)
    return {"n_frames": len(frames), "dim": dim, "n_tokens": n_tok, "grid": list(grid),
            "bad_frames": bad}


def finalize(cfg: TeacherConfig, inputs: Inputs,
             parts: Mapping[str, tuple[Path, dict]], out: Path) -> dict:
    summaries = [s for _, s in parts.values()]
    if not summaries:
        raise ValueError(f"teacher: no frames in splits {cfg.splits}")
    dims = {(s["dim"], s["n_tokens"]) for s in summaries}
    if len(dims) != 1:
        raise ValueError(f"teacher partitions disagree on (dim, n_tokens): {sorted(dims)}")
    dim, n_tok = dims.pop()
    return {"dim": dim, "n_tokens": n_tok, "grid": list(cfg.grid),
            "n_frames": sum(s["n_frames"] for s in summaries),
            "bad_frames": sorted((b for s in summaries for b in s.get("bad_frames", [])),
                                 key=lambda b: b["frame_id"])}

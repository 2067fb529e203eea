"""`siglip_prior` (demo profile): pretrain the small SigLIP vision tower that stands in for the
paper's pretrained SigLIP teacher; `teacher` then loads it, frozen, through its real
local-directory path.

The paper's SigLIP arrives pretrained on web images it never saw paired with K-RADAR, so its
patch tokens already say what is where. A random tower does not (decision 0066), and a tower
trained on the dataset's 12 train sequences learns those scenes, not objects (decision 0067).
So this stage does what web pretraining does, at demo scale: it renders its own broad corpus —
thousands of random scenes, each with its own road, light, weather and traffic
(`stages.kradar.camera_corpus`) — and trains the tower to read each scene's caption content
(object count; counts per class word, per bearing sector and per range band, inside the radar
FOV) linearly from its mean patch token. Each scene is rendered twice, the second time under
another road, light and weather, and the patch tokens of the two views are pulled together
(`invariance`): the teacher's tokens then describe the objects more than the look of the
scene, which the radar cannot see. No dataset frame is trained on; the dataset's val frames
only measure how well the tower transfers (`metrics.dataset_val_count_rmse`).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

from artifacts.view import Artifact
from schemas.siglip_prior import SiglipPriorConfig
from stages.common.progress import track
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `siglip_prior` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("val")]

RANGE_BANDS = 4  # equal bands over [0, fov_max_range_m]


def target_names(cfg: SiglipPriorConfig) -> list[str]:
    from stages.captioning.sectors import NAMES
    from stages.captioning.vocab import WORDS

    band = cfg.fov_max_range_m / RANGE_BANDS
    return (["count"] + [f"class:{w}" for w in WORDS] + [f"sector:{s}" for s in NAMES]
            + [f"range:{i * band:g}-{(i + 1) * band:g} m" for i in range(RANGE_BANDS)])


def scene_targets(objects: list[dict], cfg: SiglipPriorConfig) -> list[float]:
    """What a caption says about a scene, as numbers (the order of `target_names`): objects in
    the FOV; how many of each class word, in each sector and in each range band."""
    from stages.captioning.sectors import N_SECTORS, sector_of
    from stages.captioning.vocab import WORDS, class_word
    from stages.common.frames import fov_objects

    fov = fov_objects({"objects": objects}, cfg.fov_max_range_m, cfg.fov_max_abs_azimuth_deg)
    words = [class_word(o["class"]) for o in fov]
    sectors = [sector_of(o["azimuth_deg"]) for o in fov]
    bands = [min(int(o["range_m"] / cfg.fov_max_range_m * RANGE_BANDS), RANGE_BANDS - 1)
             for o in fov]
    return ([float(len(fov))] + [float(words.count(w)) for w in WORDS]
            + [float(sectors.count(s)) for s in range(N_SECTORS)]
            + [float(bands.count(b)) for b in range(RANGE_BANDS)])


def build_tower(cfg: SiglipPriorConfig):
    from transformers import SiglipVisionConfig, SiglipVisionModel

    return SiglipVisionModel(SiglipVisionConfig(**cfg.vision.model_dump()))


def summary(tower, pixels, batch_size: int = 128):
    """Mean patch token (N, D) of every image: what the linear read-out sees."""
    import torch

    out = []
    with torch.no_grad():
        for i in range(0, len(pixels), batch_size):
            x = pixels[i:i + batch_size].float()
            out.append(tower(pixel_values=x).last_hidden_state.mean(1))
    return torch.cat(out)


def dataset_val(inputs: Inputs, cfg: SiglipPriorConfig):
    """(pixel values, object counts) of the dataset's val frames: for measuring transfer only."""
    import numpy as np
    import torch

    from stages.common.frames import fov_objects, read_frames
    from stages.vlm.siglip import preprocess

    frames = [r for r in read_frames(inputs["ingest"]) if r["split"] == "val"]
    if not frames:
        return None
    size = cfg.vision.image_size
    pixels = torch.from_numpy(np.stack([preprocess(r["files"]["camera"], size) for r in frames]))
    counts = torch.tensor([len(fov_objects(r, cfg.fov_max_range_m, cfg.fov_max_abs_azimuth_deg))
                           for r in frames], dtype=torch.float32)
    return pixels, counts


def run(cfg: SiglipPriorConfig, inputs: Inputs, out: Path, scratch: Path) -> dict:
    import functools
    import json

    import torch

    from stages.kradar.camera_corpus import render_corpus
    from stages.vlm.siglip import pixel_values
    from stages.training.precision import autocast
    from stages.training import optim
    from stages.training.schedule import warmup_capped_cosine

    if cfg.holdout >= cfg.corpus_size:
        raise ValueError(f"siglip_prior.holdout ({cfg.holdout}) must be smaller than "
                         f"siglip_prior.corpus_size ({cfg.corpus_size})")
    geometry = inputs["ingest"].outputs.get("geometry", "demo")
    t0 = time.perf_counter()
    views = 2 if cfg.invariance > 0 else 1
    images, scenes = render_corpus(
        geometry, cfg.corpus_size, functools.partial(pixel_values, image_size=cfg.vision.image_size),
        cfg.seed, cfg.workers, views=views,
        progress=lambda it, total: track(it, "siglip_prior: rendering scenes", total=total))
    render_s = time.perf_counter() - t0
    pixels = torch.from_numpy(images)
    targets = torch.tensor([scene_targets(s, cfg) for s in scenes], dtype=torch.float32)
    n_train = cfg.corpus_size - cfg.holdout
    # Standardised targets weigh the rare classes like the count; the statistics are the
    # training part's only.
    mean, std = targets[:n_train].mean(0), targets[:n_train].std(0).clamp_min(1e-3)
    z = (targets - mean) / std

    torch.manual_seed(cfg.seed)
    tower = build_tower(cfg)
    head = torch.nn.Linear(cfg.vision.hidden_size, targets.shape[1])
    params = list(tower.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    per_epoch = math.ceil(n_train / cfg.batch_size)
    total = cfg.epochs * per_epoch
    warmup = max(1, total // 20)

    def held_out() -> torch.Tensor:
        """Mean patch tokens of the held-out scenes' first views (eval mode)."""
        tower.eval()
        return summary(tower, pixels[n_train:, 0])

    def readout_loss(held) -> float:
        with torch.no_grad():
            return float(((head(held) - z[n_train:]) ** 2).mean())

    def step_loss(idx):
        """Read-out error on every view, plus how far a scene's patch tokens move when only
        its road, light and weather change (appearance the radar cannot see)."""
        b, v = len(idx), pixels.shape[1]
        with autocast(cfg.precision):  # bf16 where it pays (decision 0201); the loss in fp32
            tokens = tower(pixel_values=pixels[idx].flatten(0, 1).float()).last_hidden_state
        tokens = tokens.float()
        readout = ((head(tokens.mean(1)) - z[idx].repeat_interleave(v, 0)) ** 2).mean()
        if v == 1:
            return readout
        tokens = tokens.unflatten(0, (b, v))
        return readout + cfg.invariance * ((tokens[:, 1:] - tokens[:, :1]) ** 2).mean()

    val_first, losses = readout_loss(held_out()), []
    t1 = time.perf_counter()
    tower.train()
    for step in track(range(total), "siglip_prior: pretraining the vision tower", total=total):
        if step % per_epoch == 0:
            order = torch.randperm(n_train, generator=gen)
        idx = order[(step % per_epoch) * cfg.batch_size:][:cfg.batch_size]
        loss = step_loss(idx)
        losses.append(optim.step(opt, loss, params,
                                 [cfg.lr * warmup_capped_cosine(step, total, warmup)], clip=1.0))
    train_s = time.perf_counter() - t1
    held = held_out()
    val_final = readout_loss(held)

    def count_rmse(summaries, counts) -> tuple[float, float]:
        with torch.no_grad():
            pred = head(summaries)[:, 0] * std[0] + mean[0]
        return (float(((pred - counts) ** 2).mean().sqrt()),
                float(((mean[0] - counts) ** 2).mean().sqrt()))

    hold_rmse, hold_base = count_rmse(held, targets[n_train:, 0])
    metrics = {"loss_first": losses[0], "loss_final": sum(losses[-10:]) / len(losses[-10:]),
               "val_loss_first": val_first, "val_loss_final": val_final,
               "holdout_count_rmse": hold_rmse, "holdout_count_rmse_mean_baseline": hold_base,
               "steps": float(total), "render_seconds": render_s, "train_seconds": train_s}
    val = dataset_val(inputs, cfg)
    if val is not None:
        val_pixels, val_counts = val
        metrics["dataset_val_count_rmse"], metrics["dataset_val_count_rmse_mean_baseline"] = \
            count_rmse(summary(tower, val_pixels), val_counts)

    # The teacher loads a SiglipVisionModel directory, as it would a pretrained checkpoint.
    tower.eval().save_pretrained(str(out / "vision"))  # safetensors
    (out / "targets.json").write_text(json.dumps(
        {"names": target_names(cfg), "mean": mean.tolist(), "std": std.tolist()}, indent=1))
    return {"n_scenes": cfg.corpus_size, "views": views, "n_targets": int(targets.shape[1]),
            "n_params": sum(p.numel() for p in tower.parameters()),
            "mean_objects_per_scene": float(targets[:, 0].mean()), "metrics": metrics}

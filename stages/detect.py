"""`detect` stage: a set-prediction head on the Stage-1 radar encoder (issue 13; docs/detection.md).

Beside Stage 2: the `align` artifact's encoder (frozen, or fine-tuned with
`detect.finetune_encoder`) feeds a DETR-style decoder (`stages.nn.detr_head`) trained on the
train frames with Hungarian matching: class cross-entropy with a no-object class, L1 on range,
azimuth and the BEV box (x, y, l, w, sin/cos heading). Targets are the objects whose centre lies
in the captions' field of view or in K-RADAR's evaluation region.

Selection on val only: the val set loss every `eval_every` epochs picks the epoch whose weights
are kept; the confidence threshold that turns detections into captions is the one with the best
val caption F1 (unless `score_threshold` is set). Outputs for the val and test frames:

* `predictions.jsonl` — {frame_id, split, text}: a JSON caption built exactly as the GT ones
  are (same classes, half-up rounding, FOV filter, count, top-k by range), so `score` reads it
  like decode's captions;
* `boxes.jsonl` — {frame_id, split, boxes: [{class, score, x, y, l, w, heading_deg, range_m,
  azimuth_deg}]}, every query above `min_box_score`, for BEV AP;
* `head.safetensors` + `config.json` — the head (and the encoder, when fine-tuned).

Crash safety and data parallelism as in `align`: checkpoints in `scratch/` (job digest, step,
history, best weights), epoch order a function of (seed, epoch); `nproc > 1` runs
`torchrun -m stages.detect scratch/job.json` with strided shares of each global batch.
With a frozen encoder its features are computed once per split and kept in memory.
"""
from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.detect import DetectConfig
from stages.common.frames import fov_objects, read_frames
from stages.common.progress import track
from stages.detection.metrics import KRADAR_REGION

SHUFFLE_WINDOW = 4
CLASSES = ("Sedan", "Bus or Truck", "Motorcycle", "Bicycle", "Bicycle Group", "Pedestrian",
           "Pedestrian Group")                       # K-RADAR class names; index = class id
SCALES = {"range_m": 80.0, "azimuth_deg": 53.0, "size_m": 5.0}
SPLITS = ("train", "val", "test")
THRESHOLDS = tuple(round(0.05 * i, 2) for i in range(1, 20))


# ----------------------------------------------------------------------------- the job plan
def target_objects(rec: dict, captions: CaptionsConfig) -> list[dict]:
    """A frame's training targets: objects in the captions' FOV or K-RADAR's region."""
    fov = {id(o) for o in fov_objects(rec, captions.max_range_m, captions.max_abs_azimuth_deg)}
    return [o for o in rec.get("objects", [])
            if id(o) in fov or bool(KRADAR_REGION.contains(o["x"], o["y"]))]


def encode_target(o: dict) -> list[float]:
    """[class id, 8 normalised box numbers] of one object (see stages.nn.detr_head)."""
    r, a, s = SCALES["range_m"], SCALES["azimuth_deg"], SCALES["size_m"]
    h = math.radians(float(o["heading_deg"]))
    return [float(CLASSES.index(o["class"])), o["range_m"] / r, o["azimuth_deg"] / a,
            o["x"] / r, o["y"] / r, o["l"] / s, o["w"] / s, math.sin(h), math.cos(h)]


def plan(cfg: DetectConfig, inputs: Mapping[str, Artifact], scratch: Path,
         captions: CaptionsConfig) -> dict:
    import zarr

    frames = read_frames(inputs["ingest"])
    project, align = inputs["project"], inputs["align"]
    available: set[str] = set()
    for seq in project.parts:
        group = zarr.open_group(str(project.part(seq) / "radar.zarr"), mode="r")
        available.update(str(x) for x in group["frame_id"][:])
    from stages.training.data import bad_frames, usable

    # A frame project wrote as NaN is masked (decision 0160); a masked val/test frame is
    # written below with no boxes, so it stays in the scored frames.
    bad = bad_frames(inputs, "radar")
    ids, masked = {}, {}
    for s in SPLITS:
        ids[s], masked[s] = usable([r["frame_id"] for r in frames
                                    if r["split"] == s and r["frame_id"] in available], bad)
    for split in ("train", "val"):
        if not ids[split]:
            raise ValueError(f"detect: no {split} frames with radar data in the project "
                             f"artifact (check ingest.split)")
    if cfg.batch_size % cfg.nproc:
        raise ValueError(f"detect.batch_size {cfg.batch_size} is not divisible by "
                         f"detect.nproc {cfg.nproc} (each rank takes an equal share)")
    by_id = {r["frame_id"]: r for r in frames}
    for rec in frames:
        for j, o in enumerate(rec.get("objects", [])):
            missing = [k for k in ("class", "x", "y", "l", "w", "heading_deg", "range_m",
                                   "azimuth_deg") if k not in o]
            if missing or o["class"] not in CLASSES:
                raise ValueError(f"ingest frames.jsonl: frame "
                                 f"{rec['frame_id']} objects[{j}]: "
                                 + (f"lacks {', '.join(missing)}" if missing
                                    else f"unknown class {o['class']!r}"))
    targets = {s: [[encode_target(o) for o in target_objects(by_id[f], captions)] for f in fids]
               for s, fids in ids.items()}
    most = max((len(t) for ts in targets.values() for t in ts), default=0)
    if most > cfg.n_queries:
        print(f"detect: a frame has {most} target objects but detect.n_queries is "
              f"{cfg.n_queries}; the extra ones cannot be predicted", file=sys.stderr)
    align_cfg = json.loads(align.file("config.json").read_text())
    return {"cfg": cfg.model_dump(mode="json"), "project_dir": str(project.path),
            "align_dir": str(align.path), "align_key": align.key,
            "stats": {"channel": align_cfg["channels"], **align_cfg["stats"]},
            "ids": ids, "masked": masked, "targets": targets, "scratch": str(scratch)}


# ----------------------------------------------------------------------------- model pieces
def memory_levels(encoder, x, features: str) -> list:
    """The encoder features the head reads, as a list of (B, cells, channels) levels."""
    if features == "tokens":
        return [encoder(x)]
    b = encoder.backbone
    l2 = encoder.pos_embed(b.layer2(b.layer1(b.stem(x))))
    l3 = b.layer3(l2)
    l4 = b.layer4(l3)
    flat = [m.flatten(2).transpose(1, 2) for m in ((l4,) if features == "map" else (l2, l3, l4))]
    return flat


def load_encoder(job: dict):
    from stages.training.checkpoint import load_align

    encoder, _, _ = load_align(Path(job["align_dir"]))
    return encoder


def build_head(job: dict, encoder, input_shape: tuple[int, int]):
    import torch

    from stages.nn.detr_head import DetrHead

    cfg = DetectConfig.model_validate(job["cfg"])
    with torch.no_grad():
        levels = memory_levels(encoder.eval(), torch.zeros(1, encoder.in_channels, *input_shape),
                               cfg.features)
    return DetrHead([x.shape[2] for x in levels], [x.shape[1] for x in levels], len(CLASSES),
                    d_model=cfg.d_model, n_queries=cfg.n_queries, layers=cfg.layers,
                    heads=cfg.heads, ffn=cfg.ffn, dropout=cfg.dropout)


def radar_set(job: dict, split: str):
    from stages.training.data import RadarFrames

    return RadarFrames(Path(job["project_dir"]), job["ids"][split], job["stats"])


def target_tensors(rows: list[list[float]]):
    import torch

    t = torch.tensor(rows, dtype=torch.float32).reshape(-1, 9)
    return t[:, 0].long(), t[:, 1:]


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
    """Encoder features by frame index: from a frozen cache (computed once, on first use), or
    computed per batch (fine-tuning)."""

    def __init__(self, job: dict, split: str, encoder, cache: bool) -> None:
        cfg = DetectConfig.model_validate(job["cfg"])
        self.radar, self.encoder, self.features = radar_set(job, split), encoder, cfg.features
        self.split, self.batch_size, self.frozen = split, max(cfg.batch_size, 64), cache
        self._cache: list | None = None

    def __len__(self) -> int:
        return len(self.radar)

    def prepare(self) -> None:
        if self.frozen and self._cache is None:
            self._cache = cached_memory(self.encoder, self.radar, self.features,
                                        self.batch_size, self.split)

    def __call__(self, idx: list[int]) -> list:
        import torch

        if self.frozen:
            self.prepare()
            return [level[idx] for level in self._cache]
        x = torch.stack([self.radar[i] for i in idx])
        return memory_levels(self.encoder, x, self.features)


def set_loss(criterion, head, memory: Memory, targets: list, batch_size: int) -> float:
    """Mean final-layer-and-auxiliary set loss per frame over a split (eval mode)."""
    import torch

    head.eval()
    memory.encoder.eval()
    total = 0.0
    with torch.no_grad():
        for s in range(0, len(memory), batch_size):
            idx = list(range(s, min(s + batch_size, len(memory))))
            loss = criterion(head(memory(idx)), [targets[i] for i in idx])
            total += float(loss) * len(idx)
    return total / max(1, len(memory))


# ----------------------------------------------------------------------------- training
@contextmanager
def one_thread():
    """One intra-op thread for the stage: on the shared 2-core machine torch's two threads
    wait on each other when the other core is busy: a demo decoder step took 1,276 vs 177 ms
    (load 6), the stride-8 feature pass 972 vs 313 ms per 64 frames (load 3) (decision 0192).
    torchrun workers already run with OMP_NUM_THREADS=1."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train(job: dict, memories: Mapping[str, Memory] | None = None) -> None:
    """Train (or resume) the head of one job; rank 0 checkpoints into `job["scratch"]`.
    `memories` (train and val `Memory`, one process only) lets `run` share its feature cache."""
    from stages.training import ddp

    ctx = ddp.init_from_env()
    try:
        _train(job, ctx, memories)
    finally:
        ddp.shutdown()


def _trainable(cfg: DetectConfig, encoder, head):
    from collections import OrderedDict

    from torch import nn

    if cfg.finetune_encoder:
        return nn.Sequential(OrderedDict(encoder=encoder, head=head))
    return nn.Sequential(OrderedDict(head=head))


def _train(job: dict, ctx, memories: Mapping[str, Memory] | None) -> None:
    import torch

    from stages.nn.detr_head import SetCriterion
    from stages.training import ddp
    from stages.training.checkpoint import save_checkpoint, training_state
    from stages.training.job import job_digest, rank_batches, resume, step_plan
    from stages.training.schedule import warmup_then_cosine
    from stages.training.seed import seed_everything

    cfg = DetectConfig.model_validate(job["cfg"])
    scratch = Path(job["scratch"])
    if memories is None:
        encoder = load_encoder(job)
        memories = {s: Memory(job, s, encoder, cache=not cfg.finetune_encoder)
                    for s in ("train", "val")}
    train_mem, val_mem = memories["train"], memories["val"]
    encoder = train_mem.encoder
    seed_everything(cfg.seed)           # after loading the encoder (its build draws numbers)
    head = build_head(job, encoder, tuple(train_mem.radar.frame_shape[1:]))
    model = _trainable(cfg, encoder, head)
    for p in encoder.parameters():
        p.requires_grad_(cfg.finetune_encoder)
    if ctx.world > 1 and cfg.finetune_encoder:
        ddp.convert_batchnorm(model)
    groups = [{"params": list(head.parameters()), "lr": cfg.lr, "base_lr": cfg.lr}]
    if cfg.finetune_encoder:
        groups.append({"params": list(encoder.parameters()), "lr": cfg.encoder_lr,
                       "base_lr": cfg.encoder_lr})
    params = [p for g in groups for p in g["params"]]
    opt = torch.optim.AdamW(groups, weight_decay=cfg.weight_decay)
    criterion = SetCriterion(len(CLASSES), cfg.w_class, cfg.w_l1, cfg.eos_coef)
    steps_per_epoch, total, warmup = step_plan(len(train_mem), cfg.batch_size, cfg.epochs,
                                               cfg.warmup_frac, "detect")
    meta = {"job": job_digest(job), "history": [], "best": None, "done": False, "steps": total,
            "resumed_from": []}
    step, saved = resume(job, model, opt, meta, ("history", "best", "done"), "detect", total,
                         ctx.is_main)
    best_state = {k[5:]: v for k, v in saved.items() if k.startswith("best.")}
    if meta["done"]:
        return

    def checkpoint() -> None:
        if ctx.is_main:
            tensors = training_state(model, opt)
            tensors.update({f"best.{k}": v for k, v in best_state.items()})
            save_checkpoint(scratch, step, tensors, meta)

    targets = {s: [target_tensors(t) for t in job["targets"][s]] for s in ("train", "val")}
    start_epoch, skip = divmod(step, steps_per_epoch)
    for epoch in range(start_epoch, cfg.epochs):
        mine = rank_batches(train_mem.radar, cfg.seed, epoch, SHUFFLE_WINDOW, cfg.batch_size,
                            steps_per_epoch, skip, ctx.rank, ctx.world)
        skip = 0
        if ctx.is_main and cfg.finetune_encoder:
            mine_iter = track(mine, f"detect epoch {epoch + 1}/{cfg.epochs}", total=len(mine))
        else:
            mine_iter = mine
        train_mem.prepare()                 # the feature cache, outside the timing
        model.train()
        if not cfg.finetune_encoder:
            encoder.eval()
        losses, t0 = [], time.perf_counter()
        for idx in mine_iter:
            for g in opt.param_groups:
                g["lr"] = g["base_lr"] * warmup_then_cosine(step, total, warmup)
            tgt = [targets["train"][i] for i in idx]
            # DETR's normalisation: the loss denominators of the whole global batch
            norm = ddp.mean_over_ranks(criterion.normalisers(tgt, cfg.n_queries), ctx)
            loss = criterion(head(train_mem(idx)), tgt, norm)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            ddp.average_gradients(params, ctx)
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            step += 1
            losses.append(loss.item())
            if step % cfg.checkpoint_every == 0 and step % steps_per_epoch:
                checkpoint()
        seconds = time.perf_counter() - t0
        last = epoch + 1 == cfg.epochs
        if ctx.is_main and ((epoch + 1) % cfg.eval_every == 0 or last):
            val = set_loss(criterion, head, val_mem, targets["val"], cfg.batch_size)
            meta["history"].append({"epoch": epoch + 1, "step": step, "val_loss": val,
                                    "train_loss": sum(losses) / max(1, len(losses)),
                                    "steps_per_s": len(losses) / max(seconds, 1e-9)})
            print(f"detect: epoch {epoch + 1}/{cfg.epochs} train "
                  f"{meta['history'][-1]['train_loss']:.4f} val {val:.4f} "
                  f"({len(losses) / max(seconds, 1e-9):.1f} steps/s)", file=sys.stderr)
            if meta["best"] is None or val < meta["best"]["val_loss"]:
                meta["best"] = {"epoch": epoch + 1, "val_loss": val}
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        meta["done"] = last
        checkpoint()
    ddp.barrier(ctx)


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


def caption_text(dets: list[dict], threshold: float, captions: CaptionsConfig) -> str:
    """The JSON caption of the detections at or above `threshold`, built as GT captions are."""
    from stages.captioning import render

    count, objs = render.select([d for d in dets if d["score"] >= threshold],
                                top_k=captions.top_k, max_range_m=captions.max_range_m,
                                max_abs_azimuth_deg=captions.max_abs_azimuth_deg)
    return render.json_caption(count, objs, with_count=captions.json_count)


def _gt_objects(frames: list[dict], captions: CaptionsConfig) -> list:
    from stages.captioning import parse, render

    return [parse.parse(render.json_caption(*render.select(
        f["objects"], top_k=captions.top_k, max_range_m=captions.max_range_m,
        max_abs_azimuth_deg=captions.max_abs_azimuth_deg), with_count=captions.json_count),
        "json", captions.top_k).objects for f in frames]


def caption_scores(frames: list[dict], dets: list[list[dict]], threshold: float,
                   captions: CaptionsConfig, gt: list | None = None) -> dict:
    """Caption metrics (F1, range and azimuth MAE on matched objects, ...) of the head's
    captions at `threshold` against the GT captions of the same frames (`gt`: their parsed
    objects, when already known)."""
    from stages.captioning import metrics, parse

    gt = _gt_objects(frames, captions) if gt is None else gt
    pred = [parse.parse(caption_text(d, threshold, captions), "json", captions.top_k).objects
            for d in dets]
    return metrics.summarise(metrics.frame_stats(gt, pred))


def choose_threshold(frames, dets, captions: CaptionsConfig) -> tuple[float, dict]:
    """The confidence threshold with the best val caption F1 (ties: the lower one)."""
    gt = _gt_objects(frames, captions)
    best = None
    for t in THRESHOLDS:
        m = caption_scores(frames, dets, t, captions, gt)
        if best is None or (m["f1"] or 0) > (best[1]["f1"] or 0) + 1e-12:
            best = (t, m)
    return best


# ----------------------------------------------------------------------------- the stage
def run(cfg: DetectConfig, inputs: Mapping[str, Artifact], out: Path, scratch: Path, *,
        captions: CaptionsConfig) -> dict:
    with one_thread():           # features, training and prediction alike (decision 0192)
        return _run(cfg, inputs, out, scratch, captions)


def _run(cfg: DetectConfig, inputs: Mapping[str, Artifact], out: Path, scratch: Path,
         captions: CaptionsConfig) -> dict:
    from stages.common.jsonl import write_jsonl
    from stages.detection.metrics import evaluate
    from stages.training.checkpoint import save_tensors_atomic, write_json_atomic
    from stages.training.job import train_to_final_checkpoint

    scratch, out = Path(scratch), Path(out)
    t0 = time.perf_counter()
    job = plan(cfg, inputs, scratch, captions)
    encoder = load_encoder(job)
    # One process: training and prediction share one feature cache per split.
    memories = {s: Memory(job, s, encoder, cache=not cfg.finetune_encoder) for s in SPLITS
                if job["ids"][s]}
    if cfg.nproc == 1:
        for mem in memories.values():
            mem.prepare()
    t1 = time.perf_counter()
    tensors, meta = train_to_final_checkpoint(
        job, lambda j: train(j, memories if cfg.nproc == 1 else None), "stages.detect",
        cfg.nproc, "detect")
    t2 = time.perf_counter()

    head = build_head(job, encoder, tuple(memories["val"].radar.frame_shape[1:]))
    model = _trainable(cfg, encoder, head)
    model.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("best.")})
    results = {split: predict(head, memories[split], 64) for split in ("val", "test")
               if split in memories}
    frames = {r["frame_id"]: r for r in read_frames(inputs["ingest"])}

    val_frames = [frames[f] for f in job["ids"]["val"]]
    if cfg.score_threshold is None:
        threshold, val_caption = choose_threshold(val_frames, results["val"], captions)
    else:
        threshold = cfg.score_threshold
        val_caption = caption_scores(val_frames, results["val"], threshold, captions)
    val_ap = evaluate([f["objects"] for f in val_frames], results["val"],
                      [f["weather"] for f in val_frames], [f["seq"] for f in val_frames])

    rows, box_rows = [], []
    for split, dets in results.items():
        for fid, d in zip(job["ids"][split], dets):
            rows.append({"frame_id": fid, "split": split,
                         "text": caption_text(d, threshold, captions)})
            box_rows.append({"frame_id": fid, "split": split,
                             "boxes": [b for b in d if b["score"] >= cfg.min_box_score]})
    for split in ("val", "test"):
        for fid in job.get("masked", {}).get(split, []):
            rows.append({"frame_id": fid, "split": split, "text": "", "no_input": "radar"})
            box_rows.append({"frame_id": fid, "split": split, "boxes": []})
    write_jsonl(out / "predictions.jsonl", rows)
    write_jsonl(out / "boxes.jsonl", box_rows)
    t3 = time.perf_counter()
    print(f"detect: {t3 - t0:.1f} s: plan + features {t1 - t0:.1f} s, training {t2 - t1:.1f} s "
          f"({meta['step']} steps), prediction + threshold + val AP {t3 - t2:.1f} s",
          file=sys.stderr)
    save_tensors_atomic(out / "head.safetensors", dict(model.state_dict()))
    align_metrics = inputs["align"].outputs.get("metrics", {})
    metrics = {"val_loss_best": meta["best"]["val_loss"],
               "val_f1": val_caption["f1"], "val_range_mae": val_caption["range_mae"],
               "val_azimuth_mae": val_caption["azimuth_mae"],
               "val_precision": val_caption["precision"], "val_recall": val_caption["recall"],
               **{f"val_ap_{k}": v for k, v in val_ap["overall"].items()},
               **{k: align_metrics.get(k) for k in (
                   "probe_count_rmse", "probe_count_rmse_mean_baseline", "probe_bus_truck_acc",
                   "probe_bus_truck_acc_majority_baseline")}}
    cells = [int(n) for n in head.level_cells]
    write_json_atomic(out / "config.json", {
        "detect": job["cfg"], "classes": list(CLASSES), "scales": SCALES,
        "align_key": job["align_key"], "n_memory_cells": cells,
        "encoder_in_model": cfg.finetune_encoder, "score_threshold": threshold,
        # the speed stays in scratch/checkpoint.json (artifact bytes depend on inputs only)
        "history": [{k: v for k, v in h.items() if k != "steps_per_s"}
                    for h in meta["history"]],
        "best": meta["best"], "metrics": metrics})
    return {"format": "json", "features": cfg.features, "n_memory_cells": cells,
            "score_threshold": threshold, "best_epoch": meta["best"]["epoch"],
            "steps": meta["step"],
            "trainable_params": sum(p.numel() for p in model.parameters()),
            "metrics": metrics, "val_losses": [h["val_loss"] for h in meta["history"]]}


def main(argv: list[str]) -> None:
    """Worker entry point (torchrun, or a plain process): `python -m stages.detect JOB.json`."""
    from stages.training.job import worker_main

    worker_main(argv, train, "stages.detect")


if __name__ == "__main__":
    main(sys.argv[1:])

"""`detect` stage: trains a set-prediction head on the Stage-1 radar encoder (issue 13;
docs/detection.md). `detect_predict` turns it into detections and captions.

Beside Stage 2: the `align` artifact's encoder (frozen, or fine-tuned with
`detect.finetune_encoder`) feeds a DETR-style decoder (`stages.nn.detr_head`) trained on the
train frames with Hungarian matching: class cross-entropy with a no-object class, L1 on range,
azimuth and the BEV box (x, y, l, w, sin/cos heading). Targets are the objects whose centre lies
in the captions' field of view or in K-RADAR's evaluation region.

It reads the train and val frames only (docs/store.md §1.3), so a test-split edit leaves it
cached: the val set loss every `eval_every` epochs picks the epoch whose weights are kept.
Artifact: `head.safetensors` (the head, and the encoder when fine-tuned) and `config.json`
(the head's config, classes, box scales, memory cells, val-loss history and the best epoch, and
the Sedan-vs-Bus-or-Truck classifier fitted on the train targets' frames: decision 0228).

Crash safety and data parallelism as in `align`: checkpoints in `scratch/` (job digest, step,
history, best weights), epoch order a function of (seed, epoch); `nproc > 1` runs
`torchrun -m stages.detect scratch/job.json` with strided shares of each global batch.
With a frozen encoder its features are computed once per split and kept in memory.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.detect import DetectConfig
from stages.common.frames import read_frames
from stages.common.progress import track
from stages.detection.head import (CLASSES, CONFIG_FILE, HEAD_FILE, SCALES, Memory,
                                   build_head, check_objects, elevation_set, encode_target,
                                   load_encoder,
                                   one_thread, power_db_per_unit, power_stats, radar_axes,
                                   radar_frame_ids, radar_set, radar_stats, target_objects,
                                   trainable, trains_dense, visible_targets)
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `detect` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("train", "val")]
    project: Annotated[Artifact, Reads("train", "val")]
    align: Artifact

SHUFFLE_WINDOW = 4
SPLITS = ("train", "val")     # what it reads; the test frames are detect_predict's


# ----------------------------------------------------------------------------- the job plan
def plan(cfg: DetectConfig, inputs: Inputs, scratch: Path,
         captions: CaptionsConfig) -> dict:
    from stages.training.data import bad_frames, usable

    frames = [r for r in read_frames(inputs["ingest"]) if r["split"] in SPLITS]
    project, align = inputs["project"], inputs["align"]
    available = radar_frame_ids(project)
    # A frame project wrote as NaN is masked (decision 0160).
    bad = bad_frames(inputs, "radar")
    ids = {s: usable([r["frame_id"] for r in frames
                      if r["split"] == s and r["frame_id"] in available], bad)[0]
           for s in SPLITS}
    for split in SPLITS:
        if not ids[split]:
            raise ValueError(f"detect: no {split} frames with radar data in the project "
                             f"artifact (check ingest.split)")
    if cfg.batch_size % cfg.nproc:
        raise ValueError(f"detect.batch_size {cfg.batch_size} is not divisible by "
                         f"detect.nproc {cfg.nproc} (each rank takes an equal share)")
    check_objects(frames)
    by_id = {r["frame_id"]: r for r in frames}
    targets = {s: [[encode_target(o) for o in target_objects(by_id[f], captions)] for f in fids]
               for s, fids in ids.items()}
    most = max((len(t) for ts in targets.values() for t in ts), default=0)
    if most > cfg.n_queries:
        print(f"detect: a frame has {most} target objects but detect.n_queries is "
              f"{cfg.n_queries}; the extra ones cannot be predicted", file=sys.stderr)
    return {"cfg": cfg.model_dump(mode="json"), "project_dir": str(project.path),
            "align_dir": str(align.path), "align_key": align.key,
            "stats": radar_stats(align.path), "ids": ids, "targets": targets,
            "elevation_maps": bool(project.outputs.get("elevation_maps")),
            "scratch": str(scratch)}


def job_memories(job: dict, encoder) -> dict[str, Memory]:
    """The train and val `Memory` of a job."""
    cfg = DetectConfig.model_validate(job["cfg"])
    return {s: Memory(radar_set(Path(job["project_dir"]), job["ids"][s], job["stats"]),
                      encoder, cfg.features, cfg.batch_size, not cfg.finetune_encoder, s,
                      cfg.local)
            for s in SPLITS}


def target_tensors(rows: list[list[float]]):
    import torch

    t = torch.tensor(rows, dtype=torch.float32).reshape(-1, 9)
    return t[:, 0].long(), t[:, 1:]


def class_weights(train_targets: list, power: float):
    """(n_classes,) cross-entropy weights (most frequent train class / class count)^`power`,
    capped at 10 (a class with no train object gets the cap); None when `power` is 0."""
    import torch

    if not power:
        return None
    counts = torch.zeros(len(CLASSES))
    for frame in train_targets:
        for row in frame:
            counts[int(row[0])] += 1
    return (counts.max() / counts.clamp_min(1e-9)).pow(power).clamp(max=10.0)


def dense_cells(cfg: DetectConfig, head) -> int:
    """Memory cells whose dense read-out is trained (the set loss's `n_cells`): with peak
    proposals and `dense_loss` off the read-out places no query, so it is not trained."""
    return sum(head.level_cells) if trains_dense(cfg) else 0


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


def job_elevation(job: dict) -> dict | None:
    """split -> the train and val frames' elevation maps, where `project` wrote them."""
    if not job.get("elevation_maps"):
        return None
    return {s: elevation_set(Path(job["project_dir"]), job["ids"][s]) for s in ("train", "val")}


def truck_classifier(targets: dict, z: dict, stats, axes: tuple,
                     db_per_unit: float, elevation: dict | None = None) -> dict | None:
    """The Sedan-vs-Bus-or-Truck classifier (`stages.detection.extent`) fitted on the train
    targets' sedans and trucks in their frames' row z-scores `z` (split -> (N, h, w)), with its
    val AUC, the train row statistics (`stats`) that `detect_predict` standardises by, the dB of
    one unit of the power map (`power_db_per_unit`) and the train sedans' and trucks' median
    sizes (a relabelled detection's box); None when train has too few of either. With
    `elevation` (split -> the frames' elevation maps) it also reads how far up each return
    reaches (decision 0253), and says so (`elevation`)."""
    from stages.detection import extent

    rows_db = extent.db_rows(stats, db_per_unit)

    sets = {}
    for s in ("train", "val"):
        frames, rng, az, labels, dims = [], [], [], [], []
        for i, (cls, box) in enumerate(targets[s]):
            for j, c in enumerate(cls.tolist()):
                if CLASSES[c] in extent.VEHICLES:
                    frames.append(i)
                    rng.append(float(box[j, 0]) * SCALES["range_m"])
                    az.append(float(box[j, 1]) * SCALES["azimuth_deg"])
                    labels.append(CLASSES[c] == "Bus or Truck")
                    dims.append((CLASSES[c], *(float(v) * SCALES["size_m"] for v in box[j, 4:6])))
        sets[s] = (extent.features_at(z[s], axes, frames, rng, az, rows_db,
                                      elevation=None if elevation is None else elevation[s]),
                   labels)
        if s == "train":           # a relabelled box takes the train objects' size
            sizes = extent.class_sizes(*zip(*dims)) if dims else {}
    model = extent.fit(*sets["train"])
    if model is None:
        return None
    val_auc = extent.auc(model, *sets["val"])
    return {**model, "val_auc": None if math.isnan(val_auc) else round(val_auc, 4),
            "row_stats": stats.tolist(), "db_per_unit": db_per_unit, "sizes": sizes,
            "elevation": elevation is not None}


# ----------------------------------------------------------------------------- training
def train(job: dict, memories: Mapping[str, Memory] | None = None) -> None:
    """Train (or resume) the head of one job; rank 0 checkpoints into `job["scratch"]`.
    `memories` (train and val `Memory`, one process only) lets `run` share its feature cache."""
    from stages.training import ddp

    ctx = ddp.init_from_env()
    try:
        _train(job, ctx, memories)
    finally:
        ddp.shutdown()


def _train(job: dict, ctx, memories: Mapping[str, Memory] | None) -> None:
    import torch

    from stages.nn.detr_head import SetCriterion, frame_power, row_stats, row_z
    from stages.training import ddp, optim
    from stages.training.checkpoint import save_checkpoint, training_state
    from stages.training.job import job_digest, rank_batches, resume, step_plan
    from stages.training.schedule import warmup_then_cosine
    from stages.training.seed import seed_everything

    cfg = DetectConfig.model_validate(job["cfg"])
    scratch = Path(job["scratch"])
    if memories is None:
        memories = job_memories(job, load_encoder(Path(job["align_dir"])))
    train_mem, val_mem = memories["train"], memories["val"]
    encoder = train_mem.encoder
    seed_everything(cfg.seed)           # after loading the encoder (its build draws numbers)
    power_spec = power_stats(job["stats"])

    def power_of(x):                # the frames' power map, as the head finds peaks in it
        return frame_power(x, power_spec)

    head = build_head(cfg, encoder, tuple(train_mem.radar.frame_shape[1:]),
                      radar_axes(train_mem.radar), power_spec)
    # the frames' power maps, shared by the peaks' row statistics, the visible targets and
    # the truck classifier
    power = {s: mem.radar_power(power_of) for s, mem in memories.items()}
    if cfg.proposals == "peaks":
        head.set_row_stats(power["train"])
    model = trainable(cfg, encoder, head)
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
    criterion = SetCriterion(len(CLASSES), cfg.w_class, cfg.w_l1, cfg.eos_coef,
                             n_cells=dense_cells(cfg, head), w_pos=cfg.w_pos,
                             class_weights=class_weights(job["targets"]["train"],
                                                         cfg.class_balance))
    steps_per_epoch, total, warmup = step_plan(len(train_mem), cfg.batch_size, cfg.epochs,
                                               cfg.warmup_frac, "detect")
    targets = {s: [target_tensors(t) for t in job["targets"][s]] for s in ("train", "val")}
    hidden: dict[str, int] = {}
    axes, stats = radar_axes(train_mem.radar), row_stats(power["train"])
    z = {s: row_z(p, stats) for s, p in power.items()}
    del power                               # at full geometry, a few GB
    if cfg.target_min_z is not None:        # only what the frame shows (decision 0221)
        for s in z:
            targets[s], hidden[s] = visible_targets(targets[s], z[s], axes, cfg.target_min_z)
            if ctx.is_main:
                total_objects = sum(len(t) for t in job["targets"][s])
                print(f"detect: {s}: {hidden[s]} of {total_objects} target objects below "
                      f"z = {cfg.target_min_z} (not trained on)", file=sys.stderr)
    meta = {"job": job_digest(job), "history": [], "best": None, "done": False, "steps": total,
            "resumed_from": [], "targets_below_min_z": hidden,
            "truck_classifier": truck_classifier(targets, z, stats, axes,
                                                 power_db_per_unit(job["stats"]),
                                                 job_elevation(job))
            if ctx.is_main else None}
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
            tgt = [targets["train"][i] for i in idx]
            # DETR's normalisation: the loss denominators of the whole global batch
            norm = ddp.mean_over_ranks(criterion.normalisers(tgt, cfg.n_queries), ctx)
            loss = criterion(head(train_mem(idx)), tgt, norm)
            factor = warmup_then_cosine(step, total, warmup)
            losses.append(optim.step(opt, loss, params,
                                     [g["base_lr"] * factor for g in opt.param_groups],
                                     ctx=ctx, clip=cfg.grad_clip))
            step += 1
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


# ----------------------------------------------------------------------------- the stage
def run(cfg: DetectConfig, inputs: Inputs, out: Path, scratch: Path, *,
        captions: CaptionsConfig) -> dict:
    with one_thread():           # features and training alike (decision 0192)
        return _run(cfg, inputs, out, scratch, captions)


def _run(cfg: DetectConfig, inputs: Inputs, out: Path, scratch: Path,
         captions: CaptionsConfig) -> dict:
    from stages.training.checkpoint import save_tensors_atomic, write_json_atomic
    from stages.training.job import train_to_final_checkpoint

    scratch, out = Path(scratch), Path(out)
    t0 = time.perf_counter()
    job = plan(cfg, inputs, scratch, captions)
    encoder = load_encoder(Path(job["align_dir"]))
    # One process: training and the val loss share one feature cache per split.
    mems = job_memories(job, encoder)
    if cfg.nproc == 1:
        for mem in mems.values():
            mem.prepare()
    t1 = time.perf_counter()
    tensors, meta = train_to_final_checkpoint(
        job, lambda j: train(j, mems if cfg.nproc == 1 else None), "stages.detect",
        cfg.nproc, "detect")
    t2 = time.perf_counter()
    print(f"detect: {t2 - t0:.1f} s: plan + features {t1 - t0:.1f} s, training {t2 - t1:.1f} s "
          f"({meta['step']} steps)", file=sys.stderr)

    head = build_head(cfg, encoder, tuple(mems["val"].radar.frame_shape[1:]),
                      radar_axes(mems["val"].radar), power_stats(job["stats"]))
    model = trainable(cfg, encoder, head)
    model.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("best.")})
    save_tensors_atomic(out / HEAD_FILE, dict(model.state_dict()))
    cells = [int(n) for n in head.level_cells]
    trucks = meta.get("truck_classifier") or {}
    metrics = {"val_loss_best": meta["best"]["val_loss"],
               "truck_classifier_val_auc": trucks.get("val_auc")}
    write_json_atomic(out / CONFIG_FILE, {
        "detect": job["cfg"], "classes": list(CLASSES), "scales": SCALES,
        "align_key": job["align_key"], "n_memory_cells": cells,
        "encoder_in_model": cfg.finetune_encoder,
        # the speed stays in scratch/checkpoint.json (artifact bytes depend on inputs only)
        "history": [{k: v for k, v in h.items() if k != "steps_per_s"}
                    for h in meta["history"]],
        "best": meta["best"], "metrics": metrics,
        "truck_classifier": meta.get("truck_classifier")})
    return {"format": "json", "features": cfg.features, "n_memory_cells": cells,
            "best_epoch": meta["best"]["epoch"], "steps": meta["step"],
            "targets_below_min_z": meta.get("targets_below_min_z", {}),
            "trainable_params": sum(p.numel() for p in model.parameters()),
            "metrics": metrics, "val_losses": [h["val_loss"] for h in meta["history"]]}


def main(argv: list[str]) -> None:
    """Worker entry point (torchrun, or a plain process): `python -m stages.detect JOB.json`."""
    from stages.training.job import worker_main

    worker_main(argv, train, "stages.detect")


if __name__ == "__main__":
    main(sys.argv[1:])

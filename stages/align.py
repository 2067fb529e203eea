"""`align` stage: Stage 1 — regress frozen SigLIP tokens from radar (paper §III-E).

Radar encoder → projector → alignment head, trained so that the head's outputs match the
teacher's pooled SigLIP tokens of the same frame under MSE + (1 − cosine), with AdamW and a
linear-warm-up cosine schedule. Deterministic on CPU for a given seed.

Crash safety: checkpoints (safetensors + JSON manifest, `stages.training.checkpoint`) go to
`scratch/` every `checkpoint_every` steps and at every epoch end; the epoch order is a function
of (seed, epoch) only, so a resumed run skips the batches already done and continues exactly
where it stopped. Data parallel: with `nproc > 1`, `run` starts `torchrun -m stages.align
<job.json>`; every rank takes a strided share of each global batch and gradients are averaged
(`stages.training.ddp`), so N processes follow the 1-process trajectory on the same global batch.

After training, `run` computes the diagnostics in `outputs.metrics` from the final weights:
validation loss (initial, final, predict-the-mean-target baseline), linear probes on frozen
pooled 512-d features (object count RMSE, bus/truck presence accuracy, each with its trivial
baseline) and the token-norm report (projector outputs vs. the VLM's input-embedding rows).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from artifacts.view import Artifact
from schemas.align import AlignConfig
from schemas.vlm import VlmConfig
from stages.common.progress import log, track
from stages.common.frames import read_frames
from stages.training.probes import embedding_norm, pooled_features, probe_labels, probe_metrics
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `align` reads (stages/common/inputs.py). Not the demo's LM prior:
    Stage 1 never runs the LM (decision 0211)."""
    ingest: Annotated[Artifact, Reads("train", "val")]
    project: Annotated[Artifact, Reads("train", "val")]
    teacher: Annotated[Artifact, Reads("train", "val")]

SHUFFLE_WINDOW = 4  # Zarr chunks mixed per shuffle window (see stages.training.data)


# ----------------------------------------------------------------------------- the job plan
def plan(cfg: AlignConfig, inputs: Inputs, scratch: Path,
         vlm: VlmConfig) -> dict:
    """Everything training needs, as JSON (torchrun workers read it from `scratch/job.json`)."""
    from stages.kradar.zarr_io import open_group
    from stages.nn.radar_encoder import auto_output_stride
    from stages.training.precision import resolve as resolve_precision
    from stages.training.data import bad_frames, load_stats, usable
    from stages.vlm.sensors import device

    frames = read_frames(inputs["ingest"])
    project, teacher = inputs["project"], inputs["teacher"]

    def ids_in(art: Artifact, store: str) -> set[str]:
        ids: set[str] = set()
        for seq in art.parts:
            group = open_group(art.part(seq) / store)
            ids.update(str(x) for x in group["frame_id"][:])
        return ids

    available = ids_in(project, "radar.zarr") & ids_in(teacher, "teacher.zarr")
    # A frame whose radar or camera could not be read has NaN inputs or targets: masked
    # (one such frame in a batch makes every weight NaN after a step; decision 0160).
    bad = {**bad_frames(inputs, "camera"), **bad_frames(inputs, "radar")}
    split_ids, excluded = {}, {}
    for s in ("train", "val"):
        present = [r["frame_id"] for r in frames if r["split"] == s and r["frame_id"] in available]
        split_ids[s], masked = usable(present, bad)
        excluded[s] = len(masked)
    if any(excluded.values()):
        print(f"align: masked {excluded['train']} train and {excluded['val']} val frame(s) with "
              f"unreadable radar or camera data", file=sys.stderr)
    for split, ids in split_ids.items():
        if not ids:
            raise ValueError(f"align: no {split} frames present in both the project and the "
                             f"teacher artifacts (check ingest.split and teacher.splits)")
    missing = (sum(r["split"] in ("train", "val") for r in frames)
               - sum(map(len, split_ids.values())) - sum(excluded.values()))
    if missing:
        print(f"align: {missing} train/val frames lack radar or teacher data; skipped",
              file=sys.stderr)

    stats = load_stats(project.file("stats.json"))
    t_out = teacher.outputs
    try:
        grid, n_tokens, teacher_dim = list(t_out["grid"]), int(t_out["n_tokens"]), int(t_out["dim"])
    except KeyError as e:
        raise ValueError(f"teacher artifact {teacher.key[:12]}: outputs lack {e}") from e
    if cfg.pool == "avg" and grid[0] * grid[1] != n_tokens:
        raise ValueError(f"teacher grid {grid} does not give its {n_tokens} tokens")
    first = open_group(project.part(project.parts[0]) / "radar.zarr")["radar"]
    in_channels, input_shape = int(first.shape[1]), [int(first.shape[2]), int(first.shape[3])]
    if in_channels != len(stats["channel"]):
        raise ValueError(f"radar.zarr has {in_channels} channels, stats.json "
                         f"{len(stats['channel'])}")
    if cfg.batch_size % cfg.nproc:
        raise ValueError(f"align.batch_size {cfg.batch_size} is not divisible by "
                         f"align.nproc {cfg.nproc} (each rank takes an equal share)")
    stride = (auto_output_stride(input_shape, grid) if cfg.output_stride == "auto"
              else cfg.output_stride)
    by_id = {r["frame_id"]: r for r in frames}
    labels = {s: [probe_labels(by_id[f], cfg.fov_max_range_m, cfg.fov_max_abs_azimuth_deg)
                  for f in ids] for s, ids in split_ids.items()}
    positions = None
    if cfg.position_weight:
        positions = position_targets(cfg, project, split_ids, by_id, stride, grid)
    return {
        "cfg": cfg.model_dump(mode="json"),
        "project_dir": str(project.path), "teacher_dir": str(teacher.path),
        "stats": stats, "train_ids": split_ids["train"], "val_ids": split_ids["val"],
        "excluded_frames": excluded,
        "labels": labels,
        "model": {
            "encoder": {"in_channels": in_channels, "pool": cfg.pool, "grid": grid,
                        "n_queries": n_tokens, "input_shape": input_shape,
                        "output_stride": stride},
            "projector": {"in_dim": 512, "hidden": vlm.hidden_size,
                          "output_norm": cfg.output_norm},
            "head": {"hidden": vlm.hidden_size, "teacher_dim": teacher_dim},
            **({"position": {"hidden": vlm.hidden_size}} if positions else {}),
        },
        **({"positions": positions} if positions else {}),
        "n_tokens": n_tokens, "scratch": str(scratch),
        "precision": resolve_precision(cfg.precision, device()),  # `auto` on this machine
    }


def position_targets(cfg: AlignConfig, project: Artifact, split_ids: dict, by_id: dict,
                     stride: int, grid: list[int]) -> dict:
    """split -> per frame the tokens' position targets (`stages.training.positions`), from the
    objects in the probes' field of view and the input bins' coordinates `project` wrote."""
    from stages.kradar.zarr_io import open_group
    from stages.training.positions import token_targets

    if cfg.pool != "avg":
        raise ValueError(f"align.position_weight needs align.pool: avg (a token per cell of the "
                         f"grid), not {cfg.pool!r}")
    group = open_group(project.part(project.parts[0]) / "radar.zarr")
    if "range_m" not in group or "azimuth_deg" not in group:
        raise ValueError(f"{project.part(project.parts[0]) / 'radar.zarr'}: no range_m / "
                         f"azimuth_deg coordinates for align.position_weight (re-run project)")
    axes = (group["range_m"][:], group["azimuth_deg"][:])
    return {s: [token_targets(by_id[f].get("objects", []), axes, stride, tuple(grid),
                              cfg.fov_max_range_m, cfg.fov_max_abs_azimuth_deg) for f in ids]
            for s, ids in split_ids.items()}


# ----------------------------------------------------------------------------- model and loss
def build_model(model_cfg: dict):
    """encoder → projector → head as one `nn.Sequential` (state keys `encoder.*`, ...), and
    with a `position` entry in `model_cfg` the position head on the projector's tokens
    (`position.*`; `forward_with_positions`)."""
    from collections import OrderedDict

    from torch import nn

    from stages.nn.align_head import PositionHead
    from stages.training.checkpoint import build_align_modules

    encoder, projector, head = build_align_modules(model_cfg)
    modules = OrderedDict(encoder=encoder, projector=projector, head=head)
    if "position" not in model_cfg:
        return nn.Sequential(modules)

    class WithPositionHead(nn.Sequential):
        """The chain, with the position head beside it, not a step of it: model(x) is the
        same prediction."""

        def forward(self, x):
            return self.head(self.projector(self.encoder(x)))

    return WithPositionHead(OrderedDict(**modules,
                                        position=PositionHead(model_cfg["position"]["hidden"])))


def forward_with_positions(model, x):
    """(teacher-space prediction, position-head output) of a model built with a position
    head: both read the same projected tokens."""
    tokens = model.projector(model.encoder(x))
    return model.head(tokens), model.position(tokens)


def alignment_loss(pred, target):
    """MSE over all elements + (1 − cosine similarity per token), both batch means."""
    import torch.nn.functional as F

    mse = F.mse_loss(pred, target)
    cos = F.cosine_similarity(pred, target, dim=-1).mean()
    return mse + (1.0 - cos)


def lr_factor(step: int, total: int, warmup: int) -> float:
    """Linear warm-up over `warmup` steps, then cosine decay to 0 at `total`."""
    from stages.training.schedule import warmup_then_cosine

    return warmup_then_cosine(step, total, warmup)


def datasets(job: dict, split: str):
    from stages.training.data import Pairs, RadarFrames, TeacherTokens

    ids = job[f"{split}_ids"]
    return Pairs(RadarFrames(Path(job["project_dir"]), ids, job["stats"]),
                 TeacherTokens(Path(job["teacher_dir"]), ids))


class WithPositions:
    """(radar, teacher tokens, position targets) of a `Pairs` set: the per-token targets
    (`stages.training.positions.token_targets`) of each frame, held in memory."""

    def __init__(self, pairs, targets) -> None:
        import torch

        self.pairs, self.teacher = pairs, pairs.teacher
        self.targets = torch.tensor(targets, dtype=torch.float32)

    def __len__(self) -> int:
        return len(self.pairs)

    def chunk_key(self, index: int):
        return self.pairs.chunk_key(index)

    def __getitem__(self, index: int):
        return (*self.pairs[index], self.targets[index])


def mean_loss(model, dataset, batch_size: int, predict=None, precision: str = "float32") -> float:
    """Per-frame mean alignment loss over a data set (eval mode, no gradients)."""
    import torch
    from torch.utils.data import DataLoader

    from stages.training.precision import autocast

    model.eval()
    dev = next(model.parameters()).device
    total, n = 0.0, 0
    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=batch_size):
            x, y = batch[0].to(dev), batch[1].to(dev)
            if predict is None:
                with autocast(precision, dev):
                    pred = model(x)
            else:
                pred = predict(y)
            total += float(alignment_loss(pred.float(), y)) * len(y)
            n += len(y)
    return total / n


# ----------------------------------------------------------------------------- training
def train(job: dict) -> None:
    """Train (or resume) one Stage 1 job; rank 0 checkpoints into `job["scratch"]`."""
    from stages.training import ddp

    ctx = ddp.init_from_env()
    try:
        _train(job, ctx)
    finally:
        ddp.shutdown()


def _train(job: dict, ctx) -> None:
    import torch
    from torch.utils.data import DataLoader

    from stages.training import ddp, optim
    from stages.training.checkpoint import save_checkpoint, training_state
    from stages.training.job import job_digest, rank_batches, resume, step_plan
    from stages.training.positions import position_loss
    from stages.training.precision import autocast
    from stages.training.seed import seed_everything
    from stages.vlm.sensors import device

    cfg = AlignConfig.model_validate(job["cfg"])
    precision = job["precision"]
    scratch = Path(job["scratch"])
    seed_everything(cfg.seed)
    dev = device()  # the rank's GPU when there is one (paper profile), else the CPU
    model = build_model(job["model"]).to(dev)
    if ctx.world > 1:
        ddp.convert_batchnorm(model)
    params = list(model.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    train_set, val_set = datasets(job, "train"), datasets(job, "val")
    if job.get("positions"):                # the optional position loss (decision 0230)
        train_set = WithPositions(train_set, job["positions"]["train"])
    steps_per_epoch, total, warmup = step_plan(len(train_set), cfg.batch_size, cfg.epochs,
                                               cfg.warmup_frac, "align")
    meta = {"job": job_digest(job), "history": [], "val_loss_initial": None, "resumed_from": [],
            "done": False, "steps": total, "config": job["cfg"]}
    step, _ = resume(job, model, opt, meta, ("history", "val_loss_initial", "done"), "align",
                     total, ctx.is_main)
    if meta["done"]:
        return

    def checkpoint() -> None:
        if ctx.is_main:
            save_checkpoint(scratch, step, training_state(model, opt), meta)

    if meta["val_loss_initial"] is None and ctx.is_main:
        meta["val_loss_initial"] = mean_loss(model, val_set, cfg.batch_size, precision=precision)

    start_epoch, skip = divmod(step, steps_per_epoch)
    for epoch in range(start_epoch, cfg.epochs):
        mine = rank_batches(train_set, cfg.seed, epoch, SHUFFLE_WINDOW, cfg.batch_size,
                            steps_per_epoch, skip, ctx.rank, ctx.world)
        skip = 0
        loader = DataLoader(train_set, batch_sampler=mine, num_workers=cfg.workers)
        if ctx.is_main:  # the epoch's log line is below, with the val loss
            loader = track(loader, f"align epoch {epoch + 1}/{cfg.epochs}", total=len(mine),
                           summary=False)
        t0 = time.perf_counter()
        model.train()
        losses, position_losses = [], []
        for batch in loader:
            x, y = batch[0].to(dev, non_blocking=True), batch[1].to(dev, non_blocking=True)
            with autocast(precision, dev):  # bf16 matmuls/convs where they pay (decision 0201)
                if len(batch) > 2:
                    pred, pos = forward_with_positions(model, x)
                else:
                    pred = model(x)
            loss = alignment_loss(pred.float(), y)
            if len(batch) > 2:
                pos_loss = position_loss(pos.float(), batch[2].to(dev))
                position_losses.append(float(pos_loss.detach()))
                loss = loss + cfg.position_weight * pos_loss
            if not torch.isfinite(loss):
                hint = (" or bf16 arithmetic overflowed: rerun with -s align.precision=float32"
                        if precision == "bfloat16" else "")
                raise FloatingPointError(
                    f"align: loss {loss.item()} at step {step}: a batch holds a non-finite "
                    f"radar frame or teacher token that no bad-frame list names (re-run "
                    f"project/teacher with this code so their manifests list it){hint}")
            losses.append(optim.step(opt, loss, params, [cfg.lr * lr_factor(step, total, warmup)],
                                     ctx=ctx))
            step += 1
            if step % cfg.checkpoint_every == 0 and step % steps_per_epoch:
                checkpoint()
        if ctx.is_main:
            val = mean_loss(model, val_set, cfg.batch_size, precision=precision)
            meta["history"].append({"epoch": epoch + 1, "step": step, "val_loss": val,
                                    "train_loss": sum(losses) / max(1, len(losses)),
                                    **({"train_position_loss": sum(position_losses)
                                        / len(position_losses)} if position_losses else {})})
            log(f"align: epoch {epoch + 1}/{cfg.epochs} step {step} "
                f"train {meta['history'][-1]['train_loss']:.4f} val {val:.4f} "
                + (f"position {meta['history'][-1]['train_position_loss']:.4f} "
                   if position_losses else "")
                + f"({time.perf_counter() - t0:.1f} s)")
        meta["done"] = epoch + 1 == cfg.epochs
        checkpoint()
    ddp.barrier(ctx)


# ----------------------------------------------------------------------------- diagnostics
def vlm_model_dir(vlm: VlmConfig) -> Path | None:
    """`vlm.path` (a real VLM), else None; checks H against it. The demo's `lm_prior` is not an
    input (decision 0211): `decode` reports its embedding norm beside the projected tokens'."""
    if not vlm.path:
        return None
    path = Path(vlm.path)
    cfg_path = path / "config.json"
    if cfg_path.exists():
        conf = json.loads(cfg_path.read_text())
        hidden = conf.get("text_config", {}).get("hidden_size", conf.get("hidden_size"))
        if hidden is not None and hidden != vlm.hidden_size:
            raise ValueError(f"vlm.hidden_size is {vlm.hidden_size} but {cfg_path} says "
                             f"hidden_size {hidden}")
    return path


def diagnostics(job: dict, model, vlm_dir: Path | None) -> dict:
    """The Stage-1 report: the predict-the-mean-target val loss, the linear probes
    (stages.training.probes) and the token norms."""
    import torch
    from torch.utils.data import DataLoader

    cfg = AlignConfig.model_validate(job["cfg"])
    train_set, val_set = datasets(job, "train"), datasets(job, "val")

    # Predict-the-mean-target baseline: the per-token mean of the train teacher tokens.
    mean_target = torch.zeros(job["n_tokens"], job["model"]["head"]["teacher_dim"],
                              dtype=torch.float64)
    for y in DataLoader(train_set.teacher, batch_size=64):
        mean_target += y.double().sum(0)
    mean_target = (mean_target / len(train_set)).float()
    baseline = mean_loss(model, val_set, cfg.batch_size,
                         predict=lambda y: mean_target.to(y.device).expand_as(y))

    model.eval()
    f_train, _ = pooled_features(model.encoder, model.projector, train_set, cfg.batch_size)
    f_val, proj_norm = pooled_features(model.encoder, model.projector, val_set, cfg.batch_size)
    groups = [i.split("/")[0] for i in job["train_ids"]]
    return {
        **(position_metrics(model, val_set, job["positions"]["val"], cfg.batch_size)
           if job.get("positions") else {}),
        "val_loss_mean_baseline": baseline,
        **probe_metrics(f_train, job["labels"]["train"], f_val, job["labels"]["val"], groups),
        "token_norm_projector": proj_norm,
        "token_norm_embedding": embedding_norm(vlm_dir),
    }


def position_metrics(model, val_set, targets, batch_size: int) -> dict:
    """The position head on val: its loss, the share of tokens whose presence it gets right,
    and the azimuth / range MAE on the tokens that hold an object (degrees, metres)."""
    import torch
    from torch.utils.data import DataLoader

    from stages.training.positions import AZIMUTH_SCALE_DEG, RANGE_SCALE_M, position_loss

    model.eval()
    dev = next(model.parameters()).device
    preds = []
    with torch.no_grad():
        for x, _ in DataLoader(val_set, batch_size=batch_size):
            preds.append(forward_with_positions(model, x.to(dev))[1].float().cpu())
    pred, target = torch.cat(preds), torch.tensor(targets, dtype=torch.float32)
    present = target[..., 0] > 0.5
    share = float(present.float().mean())

    def mae(j: int, scale: float) -> tuple[float, float]:     # the head's, a constant's
        t = target[..., j][present]
        return (float((pred[..., j][present] - t).abs().mean() * scale),
                float((t - t.median()).abs().mean() * scale))

    (az, az_const), (rng, rng_const) = mae(1, AZIMUTH_SCALE_DEG), mae(2, RANGE_SCALE_M)
    return {"val_position_loss": float(position_loss(pred, target)),
            "val_position_presence_acc": float(((pred[..., 0] > 0) == present).float().mean()),
            "val_position_presence_acc_majority": max(share, 1 - share),
            "val_position_azimuth_mae": az, "val_position_azimuth_mae_median": az_const,
            "val_position_range_mae": rng, "val_position_range_mae_median": rng_const}


# ----------------------------------------------------------------------------- the stage
def run(cfg: AlignConfig, inputs: Inputs, out: Path, scratch: Path, *,
        vlm: VlmConfig) -> dict:
    from stages.training.checkpoint import save_align
    from stages.training.job import train_to_final_checkpoint
    from stages.vlm.sensors import device

    scratch, out = Path(scratch), Path(out)
    vlm_dir = vlm_model_dir(vlm)
    job = plan(cfg, inputs, scratch, vlm)
    tensors, meta = train_to_final_checkpoint(job, train, "stages.align", cfg.nproc, "align")
    model = build_model(job["model"])
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    model.to(device())                   # the probes' feature passes, on the GPU if any
    metrics = {"val_loss_initial": meta["val_loss_initial"],
               "val_loss_final": meta["history"][-1]["val_loss"],
               "train_loss_final": meta["history"][-1]["train_loss"],
               **diagnostics(job, model, vlm_dir)}

    config = {**job["model"], "n_tokens": job["n_tokens"], "channels": job["stats"]["channel"],
              "stats": {"mean": job["stats"]["mean"], "std": job["stats"]["std"]},
              "align": job["cfg"], "steps": meta["step"], "history": meta["history"],
              "metrics": metrics}
    model.cpu()
    save_align(out, model.encoder, model.projector, model.head, config)
    return {"metrics": metrics, "excluded_frames": job["excluded_frames"],
            "channels": job["model"]["encoder"]["in_channels"],
            "n_tokens": job["n_tokens"], "hidden_size": vlm.hidden_size, "steps": meta["step"],
            "output_stride": job["model"]["encoder"]["output_stride"],
            "precision_used": job["precision"]}


def main(argv: list[str]) -> None:
    """Worker entry point (torchrun, or a plain process): `python -m stages.align JOB.json`."""
    from stages.training.job import worker_main

    worker_main(argv, train, "stages.align")


if __name__ == "__main__":
    main(sys.argv[1:])

"""`finetune`: Stage 2 of the paper. The radar encoder is frozen; the projector (initialised from
`align`) and rank-16 LoRA on the language layers' q_proj/k_proj are trained with cross-entropy on
the caption tokens, the radar tokens sitting in the image slot of the schema prompt.

Camera baseline (`encoder: camera`): a camera ResNet-18 trained end to end with a fresh projector,
no Stage 1. `encoder: radar_scratch` is the same for radar: the Stage 1 architecture (from the
align config) with fresh weights, trained end to end in Stage 2 (the paper's "without alignment"
ablation, claim C7); `encoder: radar_tuned` starts it, and the projector, from Stage 1's weights
(beyond the paper). `encoder: radar_detections` reads the frozen `detect` head's set predictions,
one token per detection its caption writes, through a fresh projector (stages/detection/tokens.py;
decisions 0233, 0236). Under `nproc > 1` the same code runs in every rank of a torchrun job
(gloo), with gradients averaged over ranks after each backward.

Because the radar encoder is frozen, its tokens are computed once per frame (cached in scratch)
instead of once per epoch.
"""
from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.detect_predict import DetectPredictConfig
from schemas.finetune import FinetuneConfig
from schemas.vlm import VlmConfig
from stages.common.progress import log, track
from stages.vlm.encoders import END_TO_END_RADAR, SENSOR_OF_ENCODER
from stages.vlm.sensors import camera_records, device, encode_radar
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `finetune` reads (stages/common/inputs.py); the LM prior when the
    VLM is the demo one."""
    ingest: Annotated[Artifact, Reads("train", "val")]
    project: Annotated[Artifact, Reads("train", "val")]
    captions: Annotated[Artifact, Reads("train", "val")]
    align: Artifact
    lm_prior: NotRequired[Artifact]
    detect: NotRequired[Artifact]


def run(cfg: FinetuneConfig, inputs: Inputs, out: Path, scratch: Path,
        vlm: VlmConfig, captions: CaptionsConfig | None = None,
        detect_predict: DetectPredictConfig | None = None) -> dict:
    job = prepare_job(cfg, inputs, out, scratch, vlm, captions, detect_predict)
    if cfg.nproc > 1:
        from stages.training.ddp import launch

        job_path = scratch / "job.json"
        job_path.write_text(json.dumps(job))
        launch(cfg.nproc, "stages.finetune", [str(job_path)])
        return json.loads((scratch / "result.json").read_text())
    return train_job(job)


def prepare_job(cfg: FinetuneConfig, inputs: Inputs, out: Path, scratch: Path,
                vlm: VlmConfig, captions: CaptionsConfig | None = None,
                detect_predict: DetectPredictConfig | None = None) -> dict:
    """Everything a training process needs, as JSON (it crosses into torchrun ranks): paths,
    configs, train captions, and the frozen encoder's tokens computed once into scratch
    (`captions`, `detect_predict`: the settings the head's written tokens follow)."""
    captions, detect_predict = captions or CaptionsConfig(), detect_predict or DetectPredictConfig()
    from stages.training.data import bad_frames
    from stages.training.precision import resolve as resolve_precision
    from stages.vlm.data import caption_format, read_captions, split
    from stages.vlm.loading import vlm_dirs

    caps = inputs["captions"]
    fmt = caption_format(caps)
    records = read_captions(caps.file("captions.jsonl"), fmt)
    # Frames whose sensor input could not be read are masked (decision 0160).
    bad = bad_frames(inputs, SENSOR_OF_ENCODER[cfg.encoder])
    (train, n_train_bad), (val, n_val_bad) = (_masked(split(records, s), bad)
                                              for s in ("train", "val"))
    if n_train_bad or n_val_bad:
        print(f"finetune: masked {n_train_bad} train and {n_val_bad} val frame(s) with "
              f"unreadable {cfg.encoder} data", file=sys.stderr)
    if not train:
        raise ValueError(f"{caps.file('captions.jsonl')}: no train-split captions"
                         + (f" with readable {cfg.encoder} data" if n_train_bad else ""))
    model_dir, tok_dir = vlm_dirs(vlm, inputs)
    precision = resolve_precision(cfg.precision, device())
    job = {"cfg": cfg.model_dump(mode="json"), "vlm": vlm.model_dump(mode="json"),
           "model_dir": str(model_dir), "tokenizer_dir": str(tok_dir),
           "align_dir": str(inputs["align"].path), "format": fmt,
           "frame_ids": [r["frame_id"] for r in train], "captions": [r[fmt] for r in train],
           "val_frame_ids": [r["frame_id"] for r in val], "val_captions": [r[fmt] for r in val],
           "out": str(out), "scratch": str(scratch),
           "excluded_frames": {"train": n_train_bad, "val": n_val_bad},
           "precision": precision,
           "encoder_precision": resolve_precision(cfg.encoder_precision, device())}
    if cfg.encoder == "radar":
        job["features"] = str(encode_radar(inputs, job["frame_ids"], scratch / "features.safetensors",
                                           precision))
        if val:
            job["val_features"] = str(encode_radar(inputs, job["val_frame_ids"],
                                                   scratch / "features_val.safetensors",
                                                   precision))
    elif cfg.encoder == "radar_detections":
        from stages.detection.tokens import encode_detections

        rule, fov = None, (captions.max_range_m, captions.max_abs_azimuth_deg)
        rest = cfg.head_tokens == "both"
        if cfg.head_tokens != "confident":
            rule = written_rule(inputs, out, detect_predict, captions, fov, rest)
        job["features"] = str(encode_detections(inputs, job["frame_ids"], cfg.detection_tokens,
                                                scratch / "detections.safetensors", rule, fov,
                                                rest, cfg.detection_digits))
        if val:
            job["val_features"] = str(encode_detections(
                inputs, job["val_frame_ids"], cfg.detection_tokens,
                scratch / "detections_val.safetensors", rule, fov, rest, cfg.detection_digits))
        if cfg.gt_statements:
            job["gt_features"] = str(encode_gt_statements(inputs, job["frame_ids"], fov, cfg,
                                                          rest, job["features"]))
    elif cfg.encoder in END_TO_END_RADAR:
        job["project_dir"] = str(inputs["project"].path)
        job["project_stats"] = str(inputs["project"].file("stats.json"))
    else:
        job["camera_frames"] = camera_records(inputs["ingest"], job["frame_ids"])
        job["val_camera_frames"] = camera_records(inputs["ingest"], job["val_frame_ids"])
    scratch.mkdir(parents=True, exist_ok=True)
    return job


def encode_gt_statements(inputs: Inputs, frame_ids: list[str], fov: tuple[float, float],
                         cfg: FinetuneConfig, rest: bool, head_tokens: str) -> Path:
    """The train frames' GT objects as head statements (`gt_statements`), saved like the head's
    tokens (`head_tokens`, their file) and as many per frame: fewer than `detection_tokens` when
    the head has fewer queries."""
    from safetensors.torch import save_file

    from stages.common.frames import read_frames
    from stages.detection.tokens import gt_statements

    by_id = {r["frame_id"]: r for r in read_frames(inputs["ingest"])}
    n_tokens = projector_tokens({"features": head_tokens})
    tokens = gt_statements([by_id[f] for f in frame_ids], fov, n_tokens, rest,
                           cfg.detection_digits)
    path = Path(head_tokens).with_name("gt_statements.safetensors")
    save_file({"tokens": tokens.contiguous()}, str(path))
    return path


def written_rule(inputs: Inputs, out: Path, detect_predict: DetectPredictConfig,
                 captions: CaptionsConfig, fov: tuple[float, float], rest: bool = False):
    """The rule the head's captions are written by, chosen on val as `detect_predict` chooses
    it; saved in the artifact (RULE_FILE) with the captions' FOV, for decode's tokens."""
    from stages.detection.rule import RULE_FILE, choose_on_val, save_rule

    rule, val_caption = choose_on_val(inputs, detect_predict, captions)
    out.mkdir(parents=True, exist_ok=True)
    save_rule(out / RULE_FILE, rule, fov, val_caption, rest)
    log(f"finetune: the head's tokens state what it writes at threshold {rule.threshold} "
        f"(val near F1 {val_caption['near_f1']:.3f})")
    return rule


def _masked(records: list[dict], bad: Mapping[str, str]) -> tuple[list[dict], int]:
    kept = [r for r in records if r["frame_id"] not in bad]
    return kept, len(records) - len(kept)


def build_captioner(job: dict, trainable: bool):
    """The frozen VLM + LoRA + projector (+ camera encoder) of a job; fresh adapters when
    `trainable`, else none attached (decode loads its own)."""
    import torch

    from stages.nn.camera_encoder import CameraEncoder
    from stages.nn.projector import Projector
    from stages.training.checkpoint import load_align
    from stages.training.precision import attention
    from stages.vlm.captioner import RadarCaptioner
    from stages.vlm.loading import load_vlm
    from stages.vlm.lora import add_lora

    cfg, vlm = job["cfg"], job["vlm"]
    model, tok = load_vlm(Path(job["model_dir"]), Path(job["tokenizer_dir"]), vlm["dtype"],
                          vlm["hidden_size"], attention(job["precision"], device()))
    if cfg.get("gradient_checkpointing"):
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    lm = add_lora(model, cfg["lora_r"], cfg["lora_alpha"], cfg["lora_dropout"],
                  cfg.get("lora_modules", "qk")) if trainable else model
    align_config = json.loads((Path(job["align_dir"]) / "config.json").read_text())
    norm = align_config.get("projector", {}).get("output_norm", "layernorm")
    if cfg["encoder"] == "radar":
        _, projector, _ = load_align(Path(job["align_dir"]))   # Stage 1 init
        encoder, n_tokens = None, int(projector_tokens(job))
    elif cfg["encoder"] == "radar_detections":  # a fresh projector from the head's statements
        torch.manual_seed(cfg["seed"])
        n_tokens, dim = projector_tokens(job, with_dim=True)
        encoder, projector = None, Projector(dim, vlm["hidden_size"], norm)
    elif cfg["encoder"] == "radar_scratch":  # Stage 1's architecture, fresh weights
        from stages.training.checkpoint import build_align_modules

        torch.manual_seed(cfg["seed"])
        encoder, projector, _ = build_align_modules(align_config)
        n_tokens = encoder.n_tokens
    elif cfg["encoder"] == "radar_tuned":  # Stage 1's weights, trained on
        encoder, projector, _ = load_align(Path(job["align_dir"]))
        encoder.requires_grad_(True)
        n_tokens = encoder.n_tokens
    else:
        torch.manual_seed(cfg["seed"])
        encoder = CameraEncoder()
        projector = Projector(encoder.dim, vlm["hidden_size"], norm)
        n_tokens = encoder.n_tokens
    projector.requires_grad_(True)
    captioner = RadarCaptioner(lm, projector, tok, job["format"], n_tokens, encoder,
                               job.get("encoder_precision", "float32"))
    return captioner.to(device()), tok


def projector_tokens(job: dict, with_dim: bool = False):
    """The number of cached tokens per frame (and their width)."""
    from safetensors import safe_open

    with safe_open(job["features"], framework="pt") as f:
        shape = f.get_slice("tokens").get_shape()
    return (shape[1], shape[2]) if with_dim else shape[1]


def train_job(job: dict) -> dict:
    """Train one job (in every rank under torchrun); rank 0 publishes the weights into `out`."""
    import torch

    from stages.training import ddp, optim
    from stages.training.checkpoint import (load_checkpoint, optimizer_tensors, restore_optimizer,
                                           save_checkpoint, write_json_atomic)
    from stages.training.data import epoch_batches, grouped_loss_scale
    from stages.training.schedule import warmup_capped_cosine
    from stages.training.seed import seed_everything
    from stages.vlm.checkpoint import restore_trainable_state, save_weights, trainable_state
    from stages.vlm.lora import trainable_parameters

    cfg = FinetuneConfig(**job["cfg"])
    ctx = ddp.init_from_env()
    seed_everything(cfg.seed)
    captioner, tok = build_captioner(job, trainable=True)
    if ctx.world > 1 and captioner.encoder is not None:
        ddp.convert_batchnorm(captioner.encoder)
    targets, weights = caption_targets(tok, job["captions"], cfg.class_weight)
    val_targets, _ = caption_targets(tok, job.get("val_captions", []), 1.0)
    get, get_val = sensor_inputs(job, cfg, ""), sensor_inputs(job, cfg, "val_")
    gt_tokens, use_gt = gt_statement_draws(job, cfg, len(targets))
    # Two learning rates: the LoRA matrices nudge a frozen LM, while the projector (and the
    # camera baseline's encoder) must carry the sensor's content into it (decision 0085).
    front = [p for m in (captioner.projector, captioner.encoder) if m is not None
             for p in m.parameters() if p.requires_grad]
    lora = [p for p in captioner.lm.parameters() if p.requires_grad]
    params = lora + front
    base_lr = [cfg.lr, cfg.projector_lr if cfg.projector_lr is not None else cfg.lr]
    opt = torch.optim.AdamW([{"params": lora, "lr": base_lr[0]}, {"params": front, "lr": base_lr[1]}],
                            weight_decay=0.0)

    n = len(targets)
    per_epoch = math.ceil(n / cfg.batch_size)
    total = cfg.epochs * per_epoch
    warmup = max(1, int(cfg.warmup_frac * total))
    ckpt_dir = Path(job["scratch"]) / "ckpt"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    start, losses, resumed, val_losses = 0, [], 0, []
    found = load_checkpoint(ckpt_dir)
    if found is not None:
        tensors, meta = found
        restore_trainable_state(captioner, {k[6:]: v for k, v in tensors.items()
                                            if k.startswith("model.")}, str(ckpt_dir))
        restore_optimizer(opt, tensors)
        start, losses, resumed = meta["step"], meta["losses"], meta["step"]
        val_losses = meta.get("val_losses", [])

    captioner.train()  # frozen weights stay frozen; train mode enables gradient checkpointing
    autocast = _autocast(job["vlm"]["dtype"], job["precision"])
    dev = device()
    tokens_seen, t0 = 0, time.perf_counter()
    t_epoch = t0
    lengths = [len(t) for t in targets]
    # What each caption weighs in a batch's (weighted) token mean: its tokens, or their weights
    mass = lengths if weights is None else [sum(w) for w in weights]
    mean_mass = sum(mass) / max(1, n)
    steps = range(start, total)
    for step in (track(steps, "finetune: Stage 2", total=len(steps)) if ctx.is_main else steps):
        epoch, i = divmod(step, per_epoch)
        if i == 0 or step == start:  # a new epoch, or a resumed run's first step
            batches = epoch_batches(lengths, cfg.batch_size, cfg.seed, epoch, cfg.length_group)
        idx = batches[i][ctx.rank::ctx.world]
        with autocast:
            x = get(idx)
            if use_gt is not None:
                x = torch.where(use_gt[epoch, idx][:, None, None], gt_tokens[idx], x)
            loss = captioner(x.to(dev), [targets[j] for j in idx],
                             None if weights is None else [weights[j] for j in idx])
            if cfg.length_group:
                # A grouped batch's token mean would weigh the tokens of short captions far more
                # than long ones'; its share of the epoch's token weight evens that out
                loss = loss * grouped_loss_scale(mass, idx, mean_mass)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"finetune: loss {loss.item()} at step {step}: a batch holds a non-finite input "
                f"that no bad-frame list names (re-run project with this code so its manifest "
                f"lists it)")
        factor = warmup_capped_cosine(step, total, warmup)
        losses.append(optim.step(opt, loss, params, [lr * factor for lr in base_lr], ctx=ctx,
                                 clip=cfg.grad_clip))
        tokens_seen += sum(len(captioner.prompt) + len(targets[j]) for j in idx)
        if (step + 1) % per_epoch == 0 and val_targets:
            # Teacher-forced caption loss on the val split after every epoch: the curve to
            # choose `epochs` by (the test split is for scoring only).
            val_losses.append(mean_caption_loss(captioner, get_val, val_targets, cfg.batch_size,
                                                autocast, dev))
            captioner.train()
            if ctx.is_main:
                log(f"finetune: epoch {epoch + 1}/{cfg.epochs} train {loss.item():.4f} "
                    f"val {val_losses[-1]:.4f} ({time.perf_counter() - t_epoch:.1f} s)")
            t_epoch = time.perf_counter()
        if ctx.is_main and ((step + 1) % cfg.checkpoint_steps == 0 or step + 1 == total):
            state = {f"model.{k}": v for k, v in trainable_state(captioner).items()}
            state.update(optimizer_tensors(opt))
            save_checkpoint(ckpt_dir, step + 1, state, {"losses": losses,
                                                        "val_losses": val_losses})
    seconds = time.perf_counter() - t0

    result = None
    if ctx.is_main:
        out = Path(job["out"])
        save_weights(captioner, out)
        counts = {"lora": sum(p.numel() for n_, p in captioner.named_parameters()
                              if p.requires_grad and "lora_" in n_),
                  "projector": sum(p.numel() for p in captioner.projector.parameters()),
                  "total": trainable_parameters(captioner)}
        write_json_atomic(out / "config.json", {
            "encoder": cfg.encoder, "format": job["format"], "n_tokens": captioner_tokens(captioner), "hidden_size": job["vlm"]["hidden_size"],
            "lora_r": cfg.lora_r, "camera_size": list(cfg.camera_size),
            "precision": job["precision"], "encoder_precision": job["encoder_precision"],
            "detection_digits": cfg.detection_digits,
            "trainable_params": counts})
        k = max(1, len(losses) // 10)
        best = min(range(len(val_losses)), key=val_losses.__getitem__) if val_losses else -1
        val_metrics = ({"val_loss_first_epoch": val_losses[0], "val_loss_final": val_losses[-1],
                        "val_loss_best": val_losses[best], "val_best_epoch": float(best + 1)}
                       if val_losses else {})
        result = {"metrics": {**val_metrics,
                              "loss_first": sum(losses[:k]) / k, "loss_final": sum(losses[-k:]) / k,
                              "steps": float(total), "resumed_from_step": float(resumed),
                              "train_tokens_per_s": tokens_seen * ctx.world / max(seconds, 1e-9),
                              "seconds": seconds},
                  "val_losses": val_losses, "format": job["format"], "encoder": cfg.encoder,
                  "excluded_frames": job.get("excluded_frames", {}),
                  "precision_used": job["precision"],
                  "n_tokens": captioner_tokens(captioner), "trainable_params": counts}
        write_json_atomic(Path(job["scratch"]) / "result.json", result)
    ddp.barrier(ctx)
    ddp.shutdown()
    return result


def sensor_inputs(job: dict, cfg: FinetuneConfig, prefix: str):
    """get(indices) → a batch of sensor inputs of the job's train (`prefix` "") or val ("val_")
    frames; None for a split without frames."""
    import torch

    if not job.get(f"{prefix}captions"):
        return None
    if cfg.encoder in ("radar", "radar_detections"):
        from safetensors.torch import load_file

        feats = load_file(job[f"{prefix}features"])["tokens"]
        return lambda idx: feats[idx]
    if cfg.encoder in END_TO_END_RADAR:
        from stages.training.data import RadarFrames, load_stats

        radar = RadarFrames(Path(job["project_dir"]), job[f"{prefix}frame_ids"],
                            load_stats(Path(job["project_stats"])))
        return lambda idx: torch.stack([radar[i] for i in idx])
    from stages.training.data import CameraFrames

    cams = CameraFrames(job[f"{prefix}camera_frames"], cfg.camera_size)
    return lambda idx: torch.stack([cams[i] for i in idx])


def gt_statement_draws(job: dict, cfg: FinetuneConfig, n: int):
    """(the train frames' GT statement tokens, (epochs, n) bool: which frame reads them in which
    epoch), drawn from `cfg.seed` alone so a resumed run draws the same; (None, None) without
    `gt_statements`."""
    import torch

    if not cfg.gt_statements or not job.get("gt_features"):
        return None, None
    from safetensors.torch import load_file

    # An own generator, offset from the seed that shuffles the batches, so the draws neither
    # move nor follow the batch order
    draws = torch.rand(cfg.epochs, n, generator=torch.Generator().manual_seed(cfg.seed + 7919))
    return load_file(job["gt_features"])["tokens"], draws < cfg.gt_statements


def caption_targets(tok, captions: list[str], class_weight: float):
    """(target ids of each caption, their loss weights): `class_weight` on class words and 1
    elsewhere, or None at weight 1 (the plain token mean). The val loss stays unweighted, so it
    is comparable across weights."""
    from stages.vlm.prompts import class_targets, target_ids

    if class_weight == 1:
        return [target_ids(tok, c) for c in captions], None
    pairs = [class_targets(tok, c) for c in captions]
    return ([ids for ids, _ in pairs],
            [[class_weight if m else 1.0 for m in mask] for _, mask in pairs])


def mean_caption_loss(captioner, get, targets, batch_size: int, autocast, dev) -> float:
    """Frame-weighted mean of the caption cross-entropy over a split (eval mode, no grad)."""
    import torch

    captioner.eval()
    total = 0.0
    with torch.no_grad(), autocast:
        for i in range(0, len(targets), batch_size):
            idx = list(range(i, min(i + batch_size, len(targets))))
            total += float(captioner(get(idx).to(dev), [targets[j] for j in idx])) * len(idx)
    return total / len(targets)


def captioner_tokens(captioner) -> int:
    return captioner.prompt.count(captioner.image_pad_id)


def _autocast(dtype: str, precision: str):
    """The VLM's own half precision when it is loaded in one (paper profile: bf16/fp16), else
    bf16 where `finetune.precision` resolves to it on this machine (decision 0201), else none."""
    import torch

    from stages.training.precision import autocast

    if dtype == "float32":
        return autocast(precision, device())
    return torch.autocast(device().type, dtype=getattr(torch, dtype))


if __name__ == "__main__":  # one torchrun rank (or a resumable single process): the job file
    train_job(json.loads(Path(sys.argv[1]).read_text()))

"""`finetune` stage: Stage 2 LoRA fine-tune of the frozen VLM on radar tokens."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import (BatchSize, Epochs, Fraction, ImageSize, LearningRate, Outputs, Precision, Procs, Section,
                   Seed, Steps)


class FinetuneConfig(Section):
    # radar: the frozen Stage 1 encoder; camera: the paper's unfrozen camera baseline;
    # radar_scratch: Stage 1's radar encoder untrained, trained end to end here (no alignment);
    # radar_tuned: Stage 1's aligned encoder and projector as the start, trained on here (beyond
    # the paper, which freezes it; decision 0215); radar_detections: the frozen `detect` head's
    # set predictions over the Stage-1 encoder, one token per query (needs detect.enabled;
    # decision 0233)
    encoder: Literal["radar", "camera", "radar_scratch", "radar_tuned",
                     "radar_detections"] = "radar_detections"
    # radar_detections: how many of the head's queries become tokens (the most confident)
    detection_tokens: int = Field(16, ge=1, le=4096)
    # radar_detections: written = the detections detect_predict's rule writes (its threshold,
    # NMS and truck relabelling, chosen on val by the same code), the rest zero (decision
    # 0236); confident = the most object-like queries, scaled by it (decision 0233); both =
    # the written ones, then the most object-like others, scaled, with a flag telling them apart
    head_tokens: Literal["written", "confident", "both"] = "written"
    # radar_detections: each token also spells its range and azimuth in the caption's decimal
    # digits, one-hot per place, beside the tent codes (decision 0241). None = the encoder's own
    # (ENCODER_DEFAULTS)
    detection_digits: bool | None = None
    # radar_detections: the share of train frames, drawn anew each epoch, whose tokens state
    # the frame's GT objects instead of the head's detections (as Faster R-CNN adds the GT
    # boxes to its proposals): a clean signal to copy from; val and test read the head's only
    # (decision 0242). None = the encoder's own (ENCODER_DEFAULTS)
    gt_statements: float | None = Field(None, ge=0, le=1)
    lora_r: int = Field(16, ge=1, le=4096)
    # None = 2 * lora_r (the paper gives the rank only)
    lora_alpha: int | None = Field(None, ge=1, le=65_536)
    lora_dropout: float = Field(0.0, ge=0, lt=1)
    # which projections of the LM's layers get LoRA: qk = the paper's q_proj, k_proj;
    # attention = + v_proj, o_proj; all = + the MLP (decision 0227); None = the encoder's own
    # (ENCODER_DEFAULTS)
    lora_modules: Literal["qk", "attention", "all"] | None = None
    # The LM's: auto = bf16 autocast where the hardware has bf16 units, with eager attention on a
    # CPU and the projector in fp32: the demo LM's epoch 1.5x as fast at val F1 -0.005 (decision
    # 0238). None = the encoder's own (ENCODER_DEFAULTS): auto where bf16 was judged on val,
    # float32 for the encoders trained end to end (decision 0240). A bf16/fp16 `vlm.dtype`
    # autocasts regardless.
    precision: Precision | None = None
    # The trainable encoder of the camera / radar_scratch baselines under bf16 autocast (the LM
    # stays at `precision`): a ResNet-18 forward+backward is ~4x faster in bf16 on AMX.
    encoder_precision: Precision = "float32"
    epochs: Epochs | None = None  # None = the encoder's own (ENCODER_DEFAULTS)
    # The caption loss's weight on class-word tokens ("sedan", "truck"), 1 on the others; 1 = the
    # plain token mean. A class word is one token of about 14 per object, and 71 % of the demo's
    # train objects are sedans: at weight 1 the LM never learns to copy a truck (decision 0237).
    # None = the encoder's own (ENCODER_DEFAULTS)
    class_weight: float | None = Field(None, gt=0, le=100)
    batch_size: BatchSize = 16  # global batch (split over nproc ranks)
    lr: LearningRate = 2e-3  # LoRA; decision 0084; a 3B model wants ~2e-4
    # projector (+ camera encoder); None = lr (decision 0085)
    projector_lr: LearningRate | None = None
    warmup_frac: Fraction = 0.05  # linear warmup, then cosine decay to 0
    grad_clip: float = Field(1.0, gt=0, le=1e6)  # max gradient norm
    gradient_checkpointing: bool = False  # paper profile: on, so the 3B model fits one GPU
    checkpoint_steps: Steps = 50  # resumable checkpoint to scratch every N optimiser steps
    # Batches of similar caption length, drawn from windows of this many random batches (0: plain
    # shuffle). Random batches are 30 % padding on the demo, grouped ones 1 %; an epoch is 27 %
    # faster but learns less per epoch, so the demo keeps random batches (decision 0070).
    length_group: int = Field(0, ge=0, le=100_000)
    # (H, W) of the camera baseline's input image
    camera_size: tuple[ImageSize, ImageSize] = (96, 192)
    seed: Seed = 0
    nproc: Procs = 1

    @model_validator(mode="before")
    @classmethod
    def _encoder_defaults(cls, data):
        """An unset (None) field of PAPER_STAGE2 takes the encoder's own default, so the
        validated config, and the recipe key, always holds the value trained with."""
        if isinstance(data, dict):
            encoder = data.get("encoder") or cls.model_fields["encoder"].default
            own = {**PAPER_STAGE2, **ENCODER_DEFAULTS.get(encoder, {})}
            data = {**data, **{k: v for k, v in own.items() if data.get(k) is None}}
        return data

    @model_validator(mode="after")
    def _gt_statements_need_the_head(self):
        if self.gt_statements and self.encoder != "radar_detections":
            raise ValueError(f"finetune.gt_statements={self.gt_statements} states GT objects as "
                             f"the head's tokens, but finetune.encoder={self.encoder!r} does not "
                             f"read the head: set finetune.encoder=radar_detections or "
                             f"finetune.gt_statements=0")
        return self

    @property
    def reads_head(self) -> bool:
        """Stage 2 reads the `detect` head's set predictions (so `detect` must run)."""
        return self.encoder == "radar_detections"


# Stage 2's recipe per encoder where it is not set. The paper's: LoRA on q/k, 4 epochs (chosen
# on the frozen encoder's val caption loss, decision 0213). The head's statements are copied
# into the caption only with LoRA on every projection (decision 0232), and their val figures
# improve up to 12 epochs (decision 0233); its class words weigh 3 in the loss (decision 0237);
# three quarters of its train frames, drawn per epoch, read their GT objects stated as the head
# states its detections, with the numbers spelled in digits (decisions 0242, 0244).
# The LM trains in bf16 where that was judged on val (`radar_detections`, `radar`: decision
# 0238); the encoders trained end to end keep it in fp32: `camera`'s val loss was higher in bf16
# on every seed, `radar_scratch`'s 0.003 higher on the mean of three seeds (1.10x as fast),
# `radar_tuned`'s 0.003 higher on every seed (1.24x as fast) (decision 0240).
PAPER_STAGE2 = {"epochs": 4, "lora_modules": "qk", "class_weight": 1.0, "precision": "auto",
                "detection_digits": False, "gt_statements": 0.0}
ENCODER_DEFAULTS = {"radar_detections": {"epochs": 12, "lora_modules": "all",
                                         "class_weight": 3.0, "detection_digits": True,
                                         "gt_statements": 0.75},
                    "camera": {"precision": "float32"},
                    "radar_scratch": {"precision": "float32"},
                    "radar_tuned": {"precision": "float32"}}


class FinetuneOutputs(Outputs):
    metrics: dict[str, float]
    format: str = "json"
    encoder: str = "radar"
    n_tokens: int = 16
    trainable_params: dict[str, int] = {}
    excluded_frames: dict[str, int] = {}  # per split: masked for unreadable sensor data
    precision_used: str = "float32"   # what `precision` resolved to on the machine that ran it
    val_losses: list[float] = []     # teacher-forced caption loss on the val split, per epoch

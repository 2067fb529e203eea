"""`lm_prior` stage (demo profile only): a small Qwen2.5-VL-class VLM and tokenizer, pretrained
on train-split captions (text-only, empty image slot) and, with `vision`, as a VLM on rendered
scenes and their captions (its own vision tower filling the image slot), then frozen as the
paper freezes Qwen (decisions 0080, 0200)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from .base import (BatchSize, Count, Fraction, LearningRate, Outputs, Precision, Procs, Section,
                   Seed, Steps, holdout_below_corpus)


class LmPriorConfig(Section):
    enabled: bool = True
    steps: Steps = 250
    seed: Seed = 0
    # BPE target; captions need few pieces, a small softmax is fast
    vocab_size: int = Field(512, ge=64, le=1_000_000)
    layers: int = Field(4, ge=1, le=256)
    heads: int = Field(4, ge=1, le=256)
    # grouped-query attention, as Qwen2.5-VL-3B (16 heads, 2 KV heads)
    kv_heads: int = Field(2, ge=1, le=256)
    batch_size: BatchSize = 32
    lr: LearningRate = 2e-3
    # bf16 autocast (+ eager attention on a CPU) where the CPU has bf16: 1.7-2.1x as fast;
    # over three LM seeds x three Stage-2 seeds, Stage 2 on it scores val F1 +0.007 at equal
    # val loss, near share -0.03 (decision 0239)
    precision: Precision = "auto"
    # VLM pretraining (decision 0200): the model's own vision tower + merger learn, jointly with
    # the LM, to caption rendered random scenes (none a dataset frame) in the captions format.
    # On: Stage 2's val caption loss 0.362 vs 0.384 text-only, val F1 0.577 vs 0.571 (decision
    # 0213); false = the text-only pretraining of decision 0080.
    vision: bool = True
    # Which tower fills the image slot in VLM pretraining: own = the model's own Qwen2.5-VL ViT
    # + merger, trained from scratch with the LM (decision 0200); siglip = the demo SigLIP that
    # `siglip_prior` trained (frozen), its patch tokens pooled to the image-token grid as
    # `teacher` pools them for Stage 1, through a trained merger (decision 0218).
    vision_tower: Literal["own", "siglip"] = "own"
    corpus_size: Count = 2000     # rendered scenes (stages/kradar/camera_corpus.py)
    holdout: int = Field(64, ge=0, le=100_000)  # of them, held out: true vs shuffled image loss
    text_fraction: Fraction = 0.5  # share of each batch that is text-only train captions
    image_tokens: int = Field(16, ge=1, le=4096)  # merged tokens per image (Stage 2's radar tokens)
    patch_size: int = Field(16, ge=2, le=64)  # pixels; image side = sqrt(tokens) * 2 * patch
    vision_layers: int = Field(2, ge=1, le=64)
    vision_width: int = Field(64, ge=8, le=4096)
    vision_heads: int = Field(2, ge=1, le=64)
    workers: Procs = 2  # rendering processes; the corpus does not depend on it

    @field_validator("kv_heads")
    @classmethod
    def _heads_divide(cls, kv_heads: int, info: ValidationInfo) -> int:
        heads = info.data.get("heads")
        if heads is not None and heads % kv_heads:
            raise ValueError(f"must divide heads ({heads})")
        return kv_heads

    @field_validator("image_tokens")
    @classmethod
    def _square(cls, n: int) -> int:
        if round(n ** 0.5) ** 2 != n:
            raise ValueError("must be a square (4, 9, 16, ...): the merged tokens of a square image")
        return n

    @field_validator("vision_heads")
    @classmethod
    def _vision_heads_divide(cls, heads: int, info: ValidationInfo) -> int:
        width = info.data.get("vision_width")
        if width is not None and width % (4 * heads):
            raise ValueError(f"4 * vision_heads must divide vision_width ({width}): the "
                             "tower's 2-D rotary embedding splits each head in four")
        return heads

    _holdout_fits = field_validator("holdout")(holdout_below_corpus)


class LmPriorOutputs(Outputs):
    vocab_size: int
    n_params: int = 0
    vision: bool = False   # pretrained as a VLM on rendered scenes
    n_scenes: int = 0
    precision_used: str = "float32"   # what `precision` resolved to on the machine that ran it
    metrics: dict[str, float] = {}

"""`siglip_prior` stage (demo profile only): a small SigLIP (image and text towers) trained with
SigLIP's sigmoid image–text loss on train-split camera/caption pairs, standing in for the
paper's pretrained SigLIP teacher as `lm_prior` stands in for pretrained Qwen."""
from __future__ import annotations

from pydantic import Field

from .base import Outputs, Section
from .teacher import SiglipDemoConfig


class SiglipTextDemoConfig(Section):
    """A small `SiglipTextConfig`; its hidden size is also the embedding size, so it must equal
    the vision tower's hidden size (SigLIP compares the two pooled embeddings directly)."""

    hidden_size: int = 64
    intermediate_size: int = 128
    num_hidden_layers: int = 2
    num_attention_heads: int = 2
    max_length: int = 48          # caption ids are padded or cut to this many words (demo max: 43)


class SiglipPriorConfig(Section):
    # Off by default: on the demo's simulated camera it converges to near-constant features,
    # a worse teacher than the random tower (decision 0066).
    enabled: bool = False
    steps: int = 300
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.05
    seed: int = 0
    vision: SiglipDemoConfig = Field(default_factory=SiglipDemoConfig)
    text: SiglipTextDemoConfig = Field(default_factory=SiglipTextDemoConfig)


class SiglipPriorOutputs(Outputs):
    vocab_size: int
    n_pairs: int
    n_params: int = 0
    metrics: dict[str, float] = {}

"""The Stage 2 network: encoder tokens → projector → prepended to the schema prompt of a frozen
Qwen2.5-VL carrying LoRA adapters. One module so DDP wraps everything trainable at once."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .generate import greedy
from .prompts import build_inputs, prompt_ids, weighted_caption_loss


class RadarCaptioner(nn.Module):
    """`lm` is the (peft-wrapped) VLM; `encoder` is set only when it is trained end to end
    (camera baseline); a frozen radar encoder runs once beforehand and its tokens come in."""

    def __init__(self, lm: nn.Module, projector: nn.Module, tokenizer, fmt: str, n_tokens: int,
                 encoder: nn.Module | None = None, encoder_precision: str = "float32") -> None:
        super().__init__()
        self.encoder_precision = encoder_precision
        self.lm = lm
        self.projector = projector
        self.encoder = encoder
        self.prompt = prompt_ids(tokenizer, fmt, n_tokens)
        self.pad_id = int(tokenizer.pad_token_id)
        self.eos_id = int(tokenizer.eos_token_id)
        self.image_pad_id = int(tokenizer.convert_tokens_to_ids("<|image_pad|>"))

    def tokens(self, features: Tensor) -> Tensor:
        """Projected radar tokens (B, T, H) from encoder tokens, or from images when the encoder
        is part of the model."""
        if self.encoder is not None:
            from stages.training.precision import autocast

            # `encoder_precision` alone decides, not an autocast the LM runs under: ResNet-18's
            # BatchNorm on small maps can turn NaN in bf16 (decision 0201).
            with torch.autocast(features.device.type, enabled=False), \
                    autocast(self.encoder_precision, features.device):
                features = self.encoder(features)
            features = features.float()
        # In fp32 under any autocast, as `decode` runs it: the head's statements carry ranges
        # and azimuths as numbers, which bf16 would round to steps of 0.25-0.5 (decision 0238).
        with torch.autocast(features.device.type, enabled=False):
            return self.projector(features.float())

    def forward(self, features: Tensor, targets: list[list[int]],
                weights: list[list[float]] | None = None) -> Tensor:
        """Mean cross-entropy over the caption tokens of the batch; with `weights` (one per
        target id), their weighted mean."""
        batch = build_inputs(self.lm, self.prompt, self.tokens(features), targets, self.pad_id,
                             self.image_pad_id, weights)
        if weights is None:
            return self.lm(**batch, use_cache=False).loss
        labels, loss_weights = batch.pop("labels"), batch.pop("loss_weights")
        return weighted_caption_loss(self.lm(**batch, use_cache=False).logits, labels,
                                     loss_weights)

    @torch.no_grad()
    def generate(self, radar_tokens: Tensor, max_new_tokens: int) -> list[list[int]]:
        """Greedy captions (token ids) for already projected radar tokens (B, T, H)."""
        batch = build_inputs(self.lm, self.prompt, radar_tokens, None, self.pad_id,
                             self.image_pad_id)
        return greedy(self.lm, batch["inputs_embeds"], batch["attention_mask"], max_new_tokens,
                      self.eos_id)

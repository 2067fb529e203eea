"""`lm_prior` (demo profile): a small Qwen2.5-VL model with a locally trained tokenizer,
pretrained on captions, then frozen by `finetune` as the paper freezes Qwen.

A randomly initialised frozen LM is no stand-in for a pretrained VLM: with LoRA on q/k only it
could barely learn the caption grammar. Pretraining on the ChatML conversation (schema prompt,
image slot, caption) gives it a real language prior, the very prior the paper's swap test checks
the radar tokens can override. Text-only (decision 0080) the image slot is empty. With `vision`
(decision 0200) the model is pretrained as what Qwen2.5-VL is, a VLM: its own vision tower and
merger fill the image slot — the same slot, with as many tokens, as Stage 2's radar tokens —
with rendered random scenes (`stages.kradar.camera_corpus`, none a dataset frame), and learn
jointly with the LM to caption them in the captions stage's format; a `text_fraction` of each
batch stays text-only on the train-split captions. With `vision_tower: siglip` (decision 0218)
the image slot is filled instead by the demo SigLIP that `siglip_prior` trained, frozen: its
patch tokens pooled to the image-token grid (as `teacher` pools them for Stage 1), through a
merger (LayerNorm, Linear, GELU, Linear) trained with the LM, as LLaVA-style VLMs pair a
pretrained vision encoder with an LM.
"""
from __future__ import annotations

import time
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.lm_prior import LmPriorConfig
from schemas.vlm import VlmConfig
from stages.common.progress import track
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `lm_prior` reads (stages/common/inputs.py)."""
    captions: Annotated[Artifact, Reads("train")]
    ingest: NotRequired[Annotated[Artifact, Reads("train")]]
    siglip_prior: NotRequired[Artifact]


def corpus(cfg: LmPriorConfig, captions: CaptionsConfig, geometry: str, fmt: str, size: int):
    """(pixel values (N, 3, S, S) float16, captions in `fmt`) of `cfg.corpus_size` rendered
    random scenes, captioned by the captions stage's own renderer and settings."""
    import functools

    import torch

    from stages.captioning import render
    from stages.kradar.camera_corpus import render_corpus
    from stages.vlm.siglip import pixel_values

    images, scenes = render_corpus(
        geometry, cfg.corpus_size, functools.partial(pixel_values, image_size=size),
        cfg.seed, cfg.workers,
        progress=lambda it, total: track(it, "lm_prior: rendering scenes", total=total))
    texts = [render.captions(objects, captions)[3 if fmt == "json" else 2] for objects in scenes]
    return torch.from_numpy(images[:, 0]), texts


def image_encoder(model, merger=None):
    """images -> image tokens: through the SigLIP merger when lm_prior trains one
    (`vision_tower: siglip`), else through the model's own vision tower."""
    from stages.vlm.vision import image_tokens

    if merger is not None:
        return lambda x: merger(x.float())
    return lambda x: image_tokens(model, x.float())


def image_caption_loss(model, tok, fmt: str, images, captions: list[str], batch_size: int = 64,
                       encode=None):
    """Mean caption cross-entropy (caption tokens only, as Stage 2) of image–caption pairs, the
    image tokens (`encode(images)`, by default the model's own tower) in the image slot."""
    import torch

    from stages.vlm.prompts import build_inputs, prompt_ids, target_ids

    encode = encode or image_encoder(model)
    model.eval()
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(captions), batch_size):
            tokens = encode(images[i:i + batch_size])
            prompt = prompt_ids(tok, fmt, tokens.shape[1])
            batch = build_inputs(model, prompt, tokens,
                                 [target_ids(tok, c) for c in captions[i:i + batch_size]],
                                 tok.pad_token_id, tok.convert_tokens_to_ids("<|image_pad|>"))
            total += float(model(**batch, use_cache=False).loss) * len(tokens)
    return total / len(captions)


def run(cfg: LmPriorConfig, inputs: Inputs, out: Path, scratch: Path,
        vlm: VlmConfig, captions: CaptionsConfig) -> dict:
    import torch

    from stages.training import optim
    from stages.training.precision import attention, autocast, resolve
    from stages.training.schedule import warmup_capped_cosine
    from stages.vlm.configs import small_config
    from stages.vlm.data import FORMATS, caption_format, read_captions, split
    from stages.vlm.prompts import (SCHEMA_PROMPTS, build_inputs, prompt_ids, prompt_text,
                                    positions, target_ids)
    from stages.vlm.tokenizer import IMAGE_PAD, special_ids, train_tokenizer
    from stages.vlm.vision import image_size, vision_config

    art = inputs["captions"]
    fmt = caption_format(art)
    records = read_captions(art.file("captions.jsonl"), fmt)
    train = split(records, "train")
    if not train:
        raise ValueError(f"{art.file('captions.jsonl')}: no train-split captions to pretrain on")

    # Both formats and both prompts go into the tokenizer so one tokenizer serves either format.
    corpus_text = [r[f] for r in train for f in FORMATS if isinstance(r.get(f), str)]
    corpus_text += list(SCHEMA_PROMPTS.values())
    tok = train_tokenizer(corpus_text, out / "tokenizer", vocab_size=cfg.vocab_size)
    prompt_text(tok, fmt)  # fails early if the chat template cannot render

    torch.manual_seed(cfg.seed)
    from transformers import Qwen2_5_VLForConditionalGeneration

    own_tower = cfg.vision and cfg.vision_tower == "own"
    tower = (vision_config(vlm.hidden_size, cfg.image_tokens, cfg.patch_size, cfg.vision_width,
                           cfg.vision_layers, cfg.vision_heads) if own_tower else None)
    config = small_config(len(tok), vlm.hidden_size, cfg.layers, cfg.heads, cfg.kv_heads,
                          token_ids=special_ids(tok), vision=tower)
    precision = resolve(cfg.precision)
    config._attn_implementation = attention(precision)  # eager under bf16 on a CPU (0238)
    model = Qwen2_5_VLForConditionalGeneration(config)
    if not own_tower:
        model.model.visual.requires_grad_(False)  # never run: radar tokens take the image slot
    siglip, merger = None, None
    if cfg.vision and cfg.vision_tower == "siglip":
        siglip, merger = siglip_tower(inputs, vlm.hidden_size)
    encode = image_encoder(model, merger)

    render_s, n_text = 0.0, cfg.batch_size
    if cfg.vision:
        if "ingest" not in inputs:
            raise ValueError("lm_prior.vision is true but no ingest artifact was given (the "
                             "camera geometry of the rendered scenes comes from it)")
        t0 = time.perf_counter()
        size = siglip.config.image_size if siglip is not None else image_size(config)
        images, texts = corpus(cfg, captions, inputs["ingest"].outputs.get("geometry", "demo"),
                               fmt, size)
        if siglip is not None:  # frozen: its pooled tokens are computed once, not per step
            images = siglip_tokens(siglip, images, cfg.image_tokens)
        render_s = time.perf_counter() - t0
        n_train = cfg.corpus_size - cfg.holdout
        pairs = [target_ids(tok, c) for c in texts[:n_train]]
        vl_prompt = prompt_ids(tok, fmt, cfg.image_tokens)
        n_text = round(cfg.batch_size * cfg.text_fraction)
    image_pad = tok.convert_tokens_to_ids(IMAGE_PAD)

    # Text-only sequences: the prompt with an empty image slot, then the caption turn.
    prompt = prompt_ids(tok, fmt, 0)
    seqs = [prompt + target_ids(tok, r[fmt]) for r in train]
    pad = tok.pad_token_id
    params = [p for p in model.parameters() if p.requires_grad]
    if merger is not None:
        params += list(merger.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=0.01)
    gen = torch.Generator().manual_seed(cfg.seed)
    warmup = max(1, cfg.steps // 20)

    def text_loss(n: int):
        idx = torch.randint(len(seqs), (min(n, len(seqs)),), generator=gen)
        batch = [seqs[i] for i in idx.tolist()]
        length = max(map(len, batch))
        ids = torch.full((len(batch), length), pad, dtype=torch.long)
        mask = torch.zeros_like(ids)
        for i, s in enumerate(batch):
            ids[i, length - len(s):] = torch.tensor(s)
            mask[i, length - len(s):] = 1
        labels = ids.masked_fill(mask == 0, -100)
        return model(input_ids=ids, attention_mask=mask, position_ids=positions(mask),
                     labels=labels, use_cache=False).loss

    def image_loss(n: int):
        idx = torch.randint(n_train, (n,), generator=gen).tolist()
        batch = build_inputs(model, vl_prompt, encode(images[idx]),
                             [pairs[i] for i in idx], pad, image_pad)
        return model(**batch, use_cache=False).loss

    losses = []
    t0 = time.perf_counter()
    model.train()
    what = "VLM pretraining on rendered scenes" if cfg.vision else "text-only pretraining"
    for step in track(range(cfg.steps), f"lm_prior: {what}"):
        n_image = cfg.batch_size - n_text
        loss = 0.0
        with autocast(precision):  # weights, optimiser state and the loss stay fp32
            if n_text:
                loss = text_loss(n_text) * (n_text / cfg.batch_size)
            if n_image:
                loss = loss + image_loss(n_image) * (n_image / cfg.batch_size)
        losses.append(optim.step(opt, loss, params,
                                 [cfg.lr * warmup_capped_cosine(step, cfg.steps, warmup)],
                                 clip=1.0))
    seconds = time.perf_counter() - t0

    metrics = {}
    if cfg.vision and cfg.holdout:
        # Does the LM read the image slot? Held-out scenes' caption loss with their own images
        # against the same captions with the images of other scenes (rolled by one).
        hold = slice(n_train, None)
        metrics["holdout_caption_loss"] = image_caption_loss(model, tok, fmt, images[hold],
                                                             texts[hold], encode=encode)
        metrics["holdout_caption_loss_shuffled"] = image_caption_loss(
            model, tok, fmt, images[hold].roll(1, 0), texts[hold], encode=encode)
    model.eval()
    model.save_pretrained(str(out / "model"))  # safetensors
    tail = losses[-max(1, len(losses) // 10):]
    metrics.update({"loss_first": losses[0] if losses else float("nan"),
                    "loss_final": sum(tail) / len(tail) if tail else float("nan"),
                    "steps": float(cfg.steps), "seconds": seconds})
    if cfg.vision:
        metrics["render_seconds"] = render_s
    if merger is not None:
        from safetensors.torch import save_file

        save_file(merger.state_dict(), str(out / "merger.safetensors"))
    return {"vocab_size": len(tok), "n_params": sum(p.numel() for p in model.parameters()),
            "vision": cfg.vision, "n_scenes": cfg.corpus_size if cfg.vision else 0,
            "precision_used": precision, "metrics": metrics}


def siglip_tower(inputs: Inputs, hidden_size: int):
    """(the frozen demo SigLIP of `siglip_prior`, a fresh merger from its width to the LM's)."""
    import torch
    from torch import nn
    from transformers import SiglipVisionModel

    art = inputs.get("siglip_prior")
    if art is None:
        raise ValueError("lm_prior.vision_tower is 'siglip' but no siglip_prior artifact was "
                         "given (siglip_prior.enabled is false or teacher.model_path is set); "
                         "set lm_prior.vision_tower=own")
    tower = SiglipVisionModel.from_pretrained(str(art.file("vision")), local_files_only=True,
                                              torch_dtype=torch.float32)
    tower.eval().requires_grad_(False)
    d = tower.config.hidden_size
    merger = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, hidden_size), nn.GELU(),
                           nn.Linear(hidden_size, hidden_size))
    return tower, merger


def siglip_tokens(tower, pixels, n_tokens: int, batch_size: int = 128):
    """(N, n_tokens, D) SigLIP patch tokens of `pixels`, pooled to the square token grid."""
    import torch

    from stages.vlm.siglip import pooled_tokens
    from stages.vlm.vision import grid_side

    side = grid_side(n_tokens)
    return torch.cat([pooled_tokens(tower, pixels[i:i + batch_size].float(), (side, side))
                      for i in range(0, len(pixels), batch_size)])

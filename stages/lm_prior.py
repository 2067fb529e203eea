"""`lm_prior` (demo profile): a small Qwen2.5-VL language model with a locally trained tokenizer,
pretrained text-only on train-split captions, then frozen by `finetune` as the paper freezes Qwen.

A randomly initialised frozen LM is no stand-in for a pretrained VLM: with LoRA on q/k only it
could barely learn the caption grammar. Pretraining on the ChatML conversation (schema prompt,
empty image slot, caption) gives it a real language prior, the very prior the paper's swap test
checks the radar tokens can override.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.lm_prior import LmPriorConfig
from schemas.vlm import VlmConfig
from stages.common.progress import track


def run(cfg: LmPriorConfig, inputs: Mapping[str, Artifact], out: Path, scratch: Path,
        vlm: VlmConfig) -> dict:
    import torch

    from stages.training.schedule import warmup_capped_cosine
    from stages.vlm.configs import small_config
    from stages.vlm.data import FORMATS, caption_format, read_captions, split
    from stages.vlm.prompts import SCHEMA_PROMPTS, prompt_ids, prompt_text, positions, target_ids
    from stages.vlm.tokenizer import special_ids, train_tokenizer

    art = inputs["captions"]
    fmt = caption_format(art)
    records = read_captions(art.file("captions.jsonl"), fmt)
    train = split(records, "train")
    if not train:
        raise ValueError(f"{art.file('captions.jsonl')}: no train-split captions to pretrain on")

    # Both formats and both prompts go into the tokenizer so one tokenizer serves either format.
    corpus = [r[f] for r in train for f in FORMATS if isinstance(r.get(f), str)]
    corpus += list(SCHEMA_PROMPTS.values())
    tok = train_tokenizer(corpus, out / "tokenizer", vocab_size=cfg.vocab_size)
    prompt_text(tok, fmt)  # fails early if the chat template cannot render

    torch.manual_seed(cfg.seed)
    from transformers import Qwen2_5_VLForConditionalGeneration

    config = small_config(len(tok), vlm.hidden_size, cfg.layers, cfg.heads, cfg.kv_heads,
                          token_ids=special_ids(tok))
    model = Qwen2_5_VLForConditionalGeneration(config)
    model.model.visual.requires_grad_(False)  # never run: radar tokens take the image slot

    # Text-only sequences: the prompt with an empty image slot, then the caption turn.
    prompt = prompt_ids(tok, fmt, 0)
    seqs = [prompt + target_ids(tok, r[fmt]) for r in train]
    pad = tok.pad_token_id
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=0.01)
    gen = torch.Generator().manual_seed(cfg.seed)
    warmup = max(1, cfg.steps // 20)
    losses = []
    t0 = time.perf_counter()
    model.train()
    for step in track(range(cfg.steps), "lm_prior: text-only pretraining"):
        for g in opt.param_groups:
            g["lr"] = cfg.lr * warmup_capped_cosine(step, cfg.steps, warmup)
        idx = torch.randint(len(seqs), (min(cfg.batch_size, len(seqs)),), generator=gen)
        batch = [seqs[i] for i in idx.tolist()]
        length = max(map(len, batch))
        ids = torch.full((len(batch), length), pad, dtype=torch.long)
        mask = torch.zeros_like(ids)
        for i, s in enumerate(batch):
            ids[i, length - len(s):] = torch.tensor(s)
            mask[i, length - len(s):] = 1
        labels = ids.masked_fill(mask == 0, -100)
        loss = model(input_ids=ids, attention_mask=mask, position_ids=positions(mask),
                     labels=labels, use_cache=False).loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        losses.append(loss.item())
    seconds = time.perf_counter() - t0

    model.eval()
    model.save_pretrained(str(out / "model"))  # safetensors
    tail = losses[-max(1, len(losses) // 10):]
    return {"vocab_size": len(tok), "n_params": sum(p.numel() for p in model.parameters()),
            "metrics": {"loss_first": losses[0] if losses else float("nan"),
                        "loss_final": sum(tail) / len(tail) if tail else float("nan"),
                        "steps": float(cfg.steps), "seconds": seconds}}

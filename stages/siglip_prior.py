"""`siglip_prior` (demo profile): a small SigLIP, image and text towers, trained with SigLIP's own
sigmoid image–text loss on train-split (front camera, prose caption) pairs; its vision tower is
then the frozen `teacher`, loaded through the teacher's real local-directory path.

A randomly initialised SigLIP is no stand-in for a pretrained one: its patch tokens carry no
object information that generalises to unseen sequences, so Stage 1 would align the radar to
scene appearance (decision 0066). Contrastive training on captions that name classes, counts,
bearings and ranges gives the tokens the semantics the paper's pretrained teacher brings.
"""
from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.siglip_prior import SiglipPriorConfig
from stages.common.progress import track

PAD, UNK = "<pad>", "<unk>"


def words(text: str) -> list[str]:
    """Lower-cased word and punctuation tokens: 'at 26 m.' -> ['at', '26', 'm', '.']."""
    return re.findall(r"\w+|[^\w\s]", text.lower())


def build_vocab(texts: list[str]) -> list[str]:
    """Deterministic word-level vocabulary: the two specials, then every word, sorted."""
    return [PAD, UNK] + sorted({w for t in texts for w in words(t)})


def encode(text: str, index: Mapping[str, int], max_length: int) -> list[int]:
    """Word ids cut or right-padded to `max_length`: SigLIP's text tower is trained on fixed-length
    padded ids without an attention mask and pools the last position."""
    ids = [index.get(w, index[UNK]) for w in words(text)][:max_length]
    return ids + [index[PAD]] * (max_length - len(ids))


def pairs(inputs: Mapping[str, Artifact], split: str) -> list[tuple[str, str]]:
    """(camera path, prose caption) of every `split` frame, in captions order."""
    from stages.common.frames import read_frames
    from stages.vlm.data import read_captions

    cameras = {r["frame_id"]: r["files"]["camera"]
               for r in read_frames(inputs["ingest"].path)}
    path = inputs["captions"].file("captions.jsonl")
    out = []
    for rec in read_captions(path, "prose"):
        if rec["split"] == split:
            if rec["frame_id"] not in cameras:
                raise KeyError(f"{path}: frame {rec['frame_id']!r} is not in ingest's frames.jsonl")
            out.append((cameras[rec["frame_id"]], rec["prose"]))
    return out


def distinct_batches(texts: list[str], size: int, gen) -> list[int]:
    """A random batch with at most one frame per caption: SigLIP's loss takes every other pair in
    the batch as a negative, and many frames share a caption ('There are no objects.')."""
    import torch

    seen, batch = set(), []
    for i in torch.randperm(len(texts), generator=gen).tolist():
        if texts[i] not in seen:
            seen.add(texts[i])
            batch.append(i)
            if len(batch) == size:
                break
    return batch


def build_model(cfg: SiglipPriorConfig, vocab_size: int):
    from transformers import SiglipConfig, SiglipModel

    v, t = cfg.vision, cfg.text
    if t.hidden_size != v.hidden_size:
        raise ValueError(f"siglip_prior.text.hidden_size ({t.hidden_size}) must equal "
                         f"siglip_prior.vision.hidden_size ({v.hidden_size}): SigLIP compares "
                         f"the two pooled embeddings directly")
    config = SiglipConfig(
        vision_config=v.model_dump(),
        text_config={"vocab_size": vocab_size, "hidden_size": t.hidden_size,
                     "intermediate_size": t.intermediate_size,
                     "num_hidden_layers": t.num_hidden_layers,
                     "num_attention_heads": t.num_attention_heads,
                     "max_position_embeddings": t.max_length,
                     "pad_token_id": 0, "bos_token_id": None, "eos_token_id": None})
    return SiglipModel(config)


def _loss(model, pixels, ids, batch):
    return model(input_ids=ids[batch], pixel_values=pixels[batch], return_loss=True).loss


def _eval_loss(model, pixels, ids, texts, size, seed) -> float:
    """Mean held-out loss over a fixed set of distinct-caption batches."""
    import torch

    if not texts:
        return float("nan")
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        losses = [_loss(model, pixels, ids, distinct_batches(texts, size, gen)).item()
                  for _ in range(4)]
    return sum(losses) / len(losses)


def run(cfg: SiglipPriorConfig, inputs: Mapping[str, Artifact], out: Path, scratch: Path) -> dict:
    import numpy as np
    import torch
    from transformers import SiglipVisionModel

    from stages.teacher import preprocess

    train, val = pairs(inputs, "train"), pairs(inputs, "val")
    if not train:
        raise ValueError(f"{inputs['captions'].file('captions.jsonl')}: no train-split captions")
    vocab = build_vocab([text for _, text in train])
    index = {w: i for i, w in enumerate(vocab)}
    size, length = cfg.vision.image_size, cfg.text.max_length

    def tensors(data):
        # Every image is decoded once (the teacher's exact preprocessing), not once per step.
        pixels = torch.from_numpy(np.stack([preprocess(cam, size) for cam, _ in data])
                                  if data else np.zeros((0, 3, size, size), np.float32))
        ids = torch.tensor([encode(text, index, length) for _, text in data],
                           dtype=torch.long).reshape(-1, length)
        return pixels, ids, [text for _, text in data]

    tr_px, tr_ids, tr_texts = tensors(train)
    va_px, va_ids, va_texts = tensors(val)

    torch.manual_seed(cfg.seed)
    model = build_model(cfg, len(vocab))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    warmup = max(1, cfg.steps // 20)
    model.eval()
    val_first = _eval_loss(model, va_px, va_ids, va_texts, cfg.batch_size, cfg.seed)
    losses = []
    t0 = time.perf_counter()
    model.train()
    for step in track(range(cfg.steps), "siglip_prior: image-text pretraining"):
        for g in opt.param_groups:  # linear warmup, cosine decay (as lm_prior)
            g["lr"] = cfg.lr * min((step + 1) / warmup,
                                   0.5 * (1 + math.cos(math.pi * step / cfg.steps)))
        loss = _loss(model, tr_px, tr_ids, distinct_batches(tr_texts, cfg.batch_size, gen))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(loss.item())
    seconds = time.perf_counter() - t0
    model.eval()
    val_final = _eval_loss(model, va_px, va_ids, va_texts, cfg.batch_size, cfg.seed)

    # The teacher loads a SiglipVisionModel directory, as it would a pretrained checkpoint.
    vision = SiglipVisionModel(model.config.vision_config)
    vision.load_state_dict(model.vision_model.state_dict())
    vision.eval().save_pretrained(str(out / "vision"))  # safetensors
    (out / "vocab.json").write_text(json.dumps({"tokens": vocab, "max_length": length}))

    tail = losses[-max(1, len(losses) // 10):]
    return {"vocab_size": len(vocab), "n_pairs": len(train),
            "n_params": sum(p.numel() for p in model.parameters()),
            "metrics": {"loss_first": losses[0] if losses else float("nan"),
                        "loss_final": sum(tail) / len(tail) if tail else float("nan"),
                        "val_loss_first": val_first, "val_loss_final": val_final,
                        "steps": float(cfg.steps), "seconds": seconds}}

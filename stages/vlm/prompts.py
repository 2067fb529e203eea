"""The Stage 2 sequence layout: a ChatML user turn whose image slot holds the radar tokens,
followed by the schema prompt, then the caption as the assistant turn.

    <|im_start|>user\n<|vision_start|> [radar token x N] <|vision_end|>{schema prompt}<|im_end|>\n
    <|im_start|>assistant\n{caption}<|im_end|>

The radar tokens go where Qwen2.5-VL puts image tokens: N `<|image_pad|>` ids are embedded and
then overwritten by the projected radar tokens (Qwen's own masked_scatter mechanism)."""
from __future__ import annotations

from .tokenizer import IMAGE_PAD, VISION_END, VISION_START

SCHEMA_PROMPTS = {
    "json": 'List the objects the radar sees, closest first, as JSON: '
            '{"objects":[{"class","azimuth_deg","range_m"}]}.',
    "prose": "Describe the objects the radar sees, closest first: how many, then each "
             "object's class, bearing and range in metres.",
}


def prompt_text(tokenizer, fmt: str) -> str:
    if fmt not in SCHEMA_PROMPTS:
        raise ValueError(f"caption format {fmt!r}: expected one of {sorted(SCHEMA_PROMPTS)}")
    content = VISION_START + IMAGE_PAD + VISION_END + SCHEMA_PROMPTS[fmt]
    return tokenizer.apply_chat_template([{"role": "user", "content": content}], tokenize=False,
                                         add_generation_prompt=True)


def prompt_ids(tokenizer, fmt: str, n_tokens: int) -> list[int]:
    """Token ids of the prompt, with the single image pad expanded to `n_tokens` pads."""
    ids = tokenizer(prompt_text(tokenizer, fmt), add_special_tokens=False)["input_ids"]
    pad = tokenizer.convert_tokens_to_ids(IMAGE_PAD)
    if ids.count(pad) != 1:
        raise ValueError(f"prompt must hold exactly one {IMAGE_PAD}, got {ids.count(pad)}")
    i = ids.index(pad)
    return ids[:i] + [pad] * n_tokens + ids[i + 1:]


def target_ids(tokenizer, caption: str) -> list[int]:
    """The assistant turn's supervised ids: the caption and the end-of-turn token that stops
    generation."""
    return tokenizer(caption, add_special_tokens=False)["input_ids"] + [tokenizer.eos_token_id]


def class_targets(tokenizer, caption: str) -> tuple[list[int], list[bool]]:
    """`target_ids(tokenizer, caption)` and, for each id, whether it is (part of) a class word:
    a surface form of `stages.captioning.vocab` ("sedan", "pedestrian group", "trucks"), found in
    the text and mapped to the ids by their character offsets, so any tokenizer and either
    caption format is covered (the JSON key "class" is not a class word). One tokenizer pass."""
    from stages.captioning.vocab import CLASS_RE

    spans = [m.span() for m in CLASS_RE.finditer(caption.lower())]
    enc = tokenizer(caption, add_special_tokens=False, return_offsets_mapping=True)
    mask = [any(s < end and start < e for s, e in spans) for start, end in enc["offset_mapping"]]
    return enc["input_ids"] + [tokenizer.eos_token_id], mask + [False]


def build_inputs(model, prompt: list[int], radar, targets: list[list[int]] | None, pad_id: int,
                 image_pad_id: int, weights: list[list[float]] | None = None):
    """Left-padded `inputs_embeds`, attention mask, position ids and labels for a batch.

    radar: (B, N, H) projected tokens, N = number of image pads in `prompt`. Labels are -100
    everywhere except the target ids (loss on caption tokens only). `weights`, one per target
    id: also `loss_weights` (B, L), aligned with the labels, 0 where they are -100."""
    import torch

    b = radar.shape[0]
    targets = targets if targets is not None else [[] for _ in range(b)]
    seqs = [prompt + t for t in targets]
    length = max(len(s) for s in seqs)
    ids = torch.full((b, length), pad_id, dtype=torch.long)
    mask = torch.zeros((b, length), dtype=torch.long)
    labels = torch.full((b, length), -100, dtype=torch.long)
    loss_weights = torch.zeros((b, length)) if weights is not None else None
    for i, (s, t) in enumerate(zip(seqs, targets)):
        start = length - len(s)
        ids[i, start:] = torch.tensor(s)
        mask[i, start:] = 1
        if t:
            labels[i, length - len(t):] = torch.tensor(t)
            if loss_weights is not None:
                if len(weights[i]) != len(t):
                    raise ValueError(f"target {i}: {len(weights[i])} loss weights for "
                                     f"{len(t)} ids")
                loss_weights[i, length - len(t):] = torch.tensor(weights[i])
    embed = model.get_input_embeddings()
    device = embed.weight.device
    ids, mask, labels = ids.to(device), mask.to(device), labels.to(device)
    embeds = embed(ids)
    slot = (ids == image_pad_id).unsqueeze(-1).expand_as(embeds)
    embeds = embeds.masked_scatter(slot, radar.to(embeds.dtype).reshape(-1))
    batch = {"inputs_embeds": embeds, "attention_mask": mask, "position_ids": positions(mask),
             "labels": labels}
    if loss_weights is not None:
        batch["loss_weights"] = loss_weights.to(device)
    return batch


def weighted_caption_loss(logits, labels, loss_weights):
    """Cross-entropy of each next token, weighted and averaged over the supervised ones: with
    all weights 1 it is the model's own (shifted, mean over labels that are not -100)."""
    import torch

    logits, labels, w = logits[:, :-1].float(), labels[:, 1:], loss_weights[:, 1:]
    ce = torch.nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]),
                                           labels.reshape(-1), ignore_index=-100,
                                           reduction="none")
    w = w.reshape(-1) * (labels.reshape(-1) != -100)
    return (ce * w).sum() / w.sum().clamp(min=1e-12)


def positions(mask):
    """Text positions that skip left padding (Qwen2.5-VL expands 2-D ids to its 3 mrope axes;
    with no image grid all three axes are the text position, as for a text-only prompt)."""
    return (mask.long().cumsum(-1) - 1).clamp(min=0)

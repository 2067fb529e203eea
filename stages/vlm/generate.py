"""Batched greedy decoding with a KV cache over `inputs_embeds` prompts.

Written out instead of `model.generate` because Qwen2.5-VL's generate keeps mrope `rope_deltas`
as model state between calls and derives positions from `input_ids`, neither of which exists
for radar prompts given as embeddings; here positions come from the attention mask, explicitly.
Greedy argmax = `do_sample=False` with `repetition_penalty=1.0` (no penalty)."""
from __future__ import annotations

from .prompts import positions


def greedy(model, inputs_embeds, attention_mask, max_new_tokens: int, eos_id: int) -> list[list[int]]:
    """Generate up to `max_new_tokens` ids per row; each row stops at (and drops) `eos_id`."""
    import torch

    b = inputs_embeds.shape[0]
    mask = attention_mask
    pos = positions(mask)
    out = model(inputs_embeds=inputs_embeds, attention_mask=mask, position_ids=pos, use_cache=True)
    cache = out.cache if hasattr(out, "cache") else out.past_key_values
    done = torch.zeros(b, dtype=torch.bool, device=mask.device)
    result = torch.full((b, max_new_tokens), eos_id, dtype=torch.long, device=mask.device)
    for step in range(max_new_tokens):
        nxt = out.logits[:, -1].argmax(-1)
        nxt = torch.where(done, torch.full_like(nxt, eos_id), nxt)
        result[:, step] = nxt
        done |= nxt == eos_id
        if bool(done.all()) or step == max_new_tokens - 1:
            break
        mask = torch.cat([mask, torch.ones((b, 1), dtype=mask.dtype, device=mask.device)], dim=1)
        pos = pos[:, -1:] + 1
        out = model(input_ids=nxt[:, None], attention_mask=mask, position_ids=pos, cache=cache,
                    use_cache=True)
        cache = out.cache if hasattr(out, "cache") else out.past_key_values
    rows = []
    for row in result.tolist():
        rows.append(row[:row.index(eos_id)] if eos_id in row else row)
    return rows

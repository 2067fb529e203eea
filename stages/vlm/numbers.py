"""The captioner's distribution over a whole number of a JSON caption (decision 0217).

Greedy decoding picks a number token by token: the sign-or-first-digit token with the most
mass, then the next. "Writes azimuth 0 for every object" (decision 0214) can therefore mean a
broad belief whose most likely first token is "0", or a belief that ignores the radar.
`number_logp` tells them apart: after the caption up to a field (`"azimuth_deg"` or
`"range_m"`), it scores every integer the field can hold, the prefix run once with a KV cache
that all candidates reuse. `bench/number_belief.py` reads the beliefs out over val frames.
"""
from __future__ import annotations

import math
import re
from collections.abc import Sequence

FIELD = re.compile(r'"(azimuth_deg|range_m)":(-?\d+)')


def candidates(max_abs_azimuth_deg: float, max_range_m: float) -> dict[str, list[int]]:
    """The integers each field can hold in a caption (captions round to whole degrees/metres)."""
    az = int(math.floor(max_abs_azimuth_deg + 0.5))
    return {"azimuth_deg": list(range(-az, az + 1)),
            "range_m": list(range(0, int(math.floor(max_range_m + 0.5)) + 1))}


def median(values: Sequence[int], logp) -> int:
    """The median of the distribution exp(logp) over `values` (renormalised)."""
    p = (logp - logp.max()).exp()
    cdf = (p / p.sum()).cumsum(0)
    return int(values[int((cdf >= 0.5).nonzero()[0])])


def number_logp(captioner, tok, tokens, fields: list[tuple[int, str]], values: Sequence[int]):
    """(len(fields), len(values)) log P(value, then a non-digit | radar tokens, caption prefix)
    for `fields` [(row of `tokens`, caption text up to and including the field's name)], the
    prefix ending where the tokenizer splits (before `":`, which BPE fuses with a minus sign).

    Raises ValueError where the tokenizer does not split the caption at the prefix's end."""
    import torch

    from .prompts import build_inputs

    pres, cands = [], []
    for _, prefix in fields:
        pre = tok(prefix, add_special_tokens=False)["input_ids"]
        for v in values:
            full = tok(prefix + '":' + str(v), add_special_tokens=False)["input_ids"]
            if full[:len(pre)] != pre:
                raise ValueError(f"the tokenizer does not split {prefix + chr(34) + ':' + str(v)!r}"
                                 f" after {prefix!r}: its number cannot be scored")
            cands.append(full[len(pre):])
        pres.append(pre)
    lm, dev, k = captioner.lm, tokens.device, len(values)
    rows = torch.tensor([row for row, _ in fields], device=dev)
    batch = build_inputs(lm, captioner.prompt, tokens[rows], pres, captioner.pad_id,
                         captioner.image_pad_id)
    width = max(map(len, cands))
    ids = torch.full((len(cands), width), captioner.pad_id, dtype=torch.long, device=dev)
    for i, c in enumerate(cands):
        ids[i, :len(c)] = torch.tensor(c)
    lengths = torch.tensor([len(c) for c in cands], device=dev)
    with torch.no_grad():
        out = lm(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                 position_ids=batch["position_ids"], use_cache=True)
        cache = out.cache if hasattr(out, "cache") else out.past_key_values
        cache.batch_repeat_interleave(k)          # every candidate continues its field's prefix
        mask = torch.cat([batch["attention_mask"].repeat_interleave(k, 0), torch.ones_like(ids)],
                         dim=1)
        pos = batch["position_ids"][:, -1:].repeat_interleave(k, 0) + 1 + torch.arange(
            width, device=dev)
        cont = lm(input_ids=ids, attention_mask=mask, position_ids=pos, cache=cache,
                  use_cache=True).logits.float().log_softmax(-1)
    # token t of a candidate is predicted by the prefix's last position for t = 0, by the
    # candidate's own position t - 1 after that
    first = out.logits[:, -1].float().log_softmax(-1).repeat_interleave(k, 0)
    steps = torch.cat([first[:, None], cont[:, :-1]], dim=1)                  # (N, W, V)
    tok_lp = steps.gather(2, ids[..., None])[..., 0]
    valid = torch.arange(width, device=dev)[None] < lengths[:, None]
    digits = torch.tensor([tok.convert_tokens_to_ids(str(d)) for d in range(10)], device=dev)
    after = cont[torch.arange(len(ids), device=dev), lengths - 1]             # (N, V)
    stop = torch.log1p(-after[:, digits].exp().sum(1).clamp(max=1 - 1e-6))  # the number ends
    return ((tok_lp * valid).sum(1) + stop).view(len(fields), k).cpu()

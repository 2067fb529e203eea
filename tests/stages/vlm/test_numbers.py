"""The captioner's whole-number distributions (decision 0217): the cached scoring equals a full
forward pass per candidate, and the median is the distribution's."""
from __future__ import annotations

import pytest
import torch

from stages.vlm.numbers import FIELD, candidates, median


def test_median_of_a_hand_built_distribution():
    values = [-2, -1, 0, 1, 2]
    # the most likely single value is 0, the median is 1 (cdf 0.1, 0.2, 0.4, 0.7)
    p = torch.tensor([0.1, 0.1, 0.2, 0.15, 0.15]) * torch.tensor([1, 1, 1, 2, 2])
    assert median(values, p.log()) == 1
    assert median(values, torch.tensor([0.0, -50, -50, -50, -50])) == -2
    assert median(values, torch.tensor([-50.0, -50, -50, -50, 0])) == 2


def test_candidates_are_the_caption_integers():
    c = candidates(53.0, 80.0)
    assert c["azimuth_deg"][0] == -53 and c["azimuth_deg"][-1] == 53 and 0 in c["azimuth_deg"]
    assert c["range_m"] == list(range(81))


def _full_logp(cap, tok, tokens, row, prefix, values, digits):
    """log P(value, then a non-digit) from one uncached forward pass per candidate."""
    from stages.vlm.prompts import build_inputs

    pre = tok(prefix, add_special_tokens=False)["input_ids"]
    out = []
    for v in values:
        full = tok(prefix + '":' + str(v), add_special_tokens=False)["input_ids"]
        assert full[:len(pre)] == pre
        b = build_inputs(cap.lm, cap.prompt, tokens[row:row + 1], [full], cap.pad_id,
                         cap.image_pad_id)
        with torch.no_grad():
            lp = cap.lm(inputs_embeds=b["inputs_embeds"], attention_mask=b["attention_mask"],
                        position_ids=b["position_ids"]).logits[0].float().log_softmax(-1)
        n, length = len(full) - len(pre), lp.shape[0]
        total = sum(float(lp[length - n + k - 1, full[len(pre) + k]]) for k in range(n))
        stop = 1 - float(lp[length - 1, digits].exp().sum())
        out.append(total + float(torch.tensor(stop).log()))
    return torch.tensor(out)


def test_cached_candidates_equal_full_passes(tiny_vlm):
    from test_vlm_core import _captioner

    from stages.vlm.numbers import number_logp

    cap, tok = _captioner(tiny_vlm[3])
    with torch.no_grad():  # non-trivial adapters (B is zero-initialised)
        for n, p in cap.lm.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    cap.eval()
    tokens = cap.projector(torch.randn(3, 4, 512)).detach()
    texts = ['{"count":2,"objects":[{"class":"sedan","azimuth_deg":-9,"range_m":13},'
             '{"class":"bus_or_truck","azimuth_deg":4,"range_m":40}]}',
             '{"count":1,"objects":[{"class":"sedan","azimuth_deg":0,"range_m":7}]}']
    digits = [tok.convert_tokens_to_ids(str(d)) for d in range(10)]
    for field, values in (("azimuth_deg", list(range(-12, 13))), ("range_m", list(range(45)))):
        # prefixes of different lengths in one batch (left padding), rows in any order
        fields = [(row, t[:m.start() + len(field) + 1]) for row, t in ((2, texts[0]), (0, texts[1]),
                                                                        (1, texts[0]))
                  for m in FIELD.finditer(t) if m.group(1) == field]
        got = number_logp(cap, tok, tokens, fields, values)
        assert got.shape == (len(fields), len(values))
        for (row, prefix), cached in zip(fields, got):
            full = _full_logp(cap, tok, tokens, row, prefix, values, digits)
            assert torch.allclose(cached, full, atol=1e-4), (prefix, cached, full)
            # the values and a longer number share the mass: what is left is > 0
            assert float(cached.exp().sum()) <= 1 + 1e-5

    class Merging:  # a tokenizer whose pieces cross the prefix's end
        def __call__(self, text, **kw):
            ids = tok(text, **kw)["input_ids"]
            return {"input_ids": [0] + ids if text[-1].isdigit() else ids}

    with pytest.raises(ValueError, match="does not split"):
        number_logp(cap, Merging(), tokens, [(0, '{"count"')], [1, 2])

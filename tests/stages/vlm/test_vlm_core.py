"""Stage 2 building blocks: 3B accounting on the meta device, loading, tokenizer, LoRA placement,
label masking, batched decoding."""
from __future__ import annotations

import math

import pytest
import torch

from schemas.vlm import VlmConfig


def test_qwen25_vl_3b_lora_and_projector_counts():
    from transformers import Qwen2_5_VLForConditionalGeneration

    from stages.nn.projector import Projector
    from stages.vlm.configs import qwen25_vl_3b_config
    from stages.vlm.lora import add_lora, trainable_parameters

    cfg = qwen25_vl_3b_config()
    text = cfg.text_config
    assert (text.hidden_size, text.num_hidden_layers, text.num_attention_heads,
            text.num_key_value_heads, text.intermediate_size, text.vocab_size) == \
        (2048, 36, 16, 2, 11008, 151936)
    with torch.device("meta"):
        model = Qwen2_5_VLForConditionalGeneration(cfg)
        lm = add_lora(model, r=16)
        projector = Projector(512, 2048, "layernorm")
    assert trainable_parameters(lm) == 3_686_400
    assert sum(p.numel() for p in projector.parameters()) == 5_251_072
    trained = {n for n, p in lm.named_parameters() if p.requires_grad}
    assert all(".language_model.layers." in n and ("q_proj" in n or "k_proj" in n) for n in trained)
    assert not any("visual" in n for n in trained)
    assert len(trained) == 36 * 2 * 2  # 36 layers x {q, k} x {A, B}


@pytest.mark.parametrize("modules, per_layer, params", [
    ("attention", 4, 7_372_800), ("all", 7, 29_933_568)])
def test_lora_beyond_q_and_k_stays_in_the_language_layers(modules, per_layer, params):
    """`finetune.lora_modules` (decision 0227): v and o (and the MLP) join q and k, in the
    language layers only."""
    from transformers import Qwen2_5_VLForConditionalGeneration

    from stages.vlm.configs import qwen25_vl_3b_config
    from stages.vlm.lora import add_lora, target_modules, trainable_parameters

    with torch.device("meta"):
        lm = add_lora(Qwen2_5_VLForConditionalGeneration(qwen25_vl_3b_config()), r=16,
                      modules=modules)
    trained = {n for n, p in lm.named_parameters() if p.requires_grad}
    assert len(trained) == 36 * per_layer * 2 and trainable_parameters(lm) == params
    assert all(".language_model.layers." in n for n in trained)
    assert any("v_proj" in n for n in trained) and any("o_proj" in n for n in trained)
    assert any("mlp" in n for n in trained) == (modules == "all")
    with pytest.raises(ValueError, match="qk, attention, all"):
        target_modules("everything")


def test_tokenizer_splits_digits_and_renders_chat(tiny_vlm):
    from stages.vlm.loading import load_vlm

    _, _, _, art = tiny_vlm
    _, tok = load_vlm(art.file("model"), art.file("tokenizer"))
    pieces = tok.tokenize('"range_m":135')
    assert [p for p in pieces if any(c.isdigit() for c in p)] == ["1", "3", "5"]
    text = tok.apply_chat_template([{"role": "user", "content": "hi"}], tokenize=False,
                                   add_generation_prompt=True)
    assert text == "<|im_start|>user\nhi<|im_end|>\n<|im_start|>assistant\n"
    assert tok.decode(tok("sedan at 13 m")["input_ids"]) == "sedan at 13 m"


def test_local_dir_loading_is_offline_and_frozen(tiny_vlm, monkeypatch):
    from stages.vlm.loading import load_vlm, vlm_dirs

    _, _, _, art = tiny_vlm
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    model_dir, tok_dir = vlm_dirs(VlmConfig(hidden_size=64), {"lm_prior": art})
    model, tok = load_vlm(model_dir, tok_dir, hidden_size=64)
    assert type(model).__name__ == "Qwen2_5_VLForConditionalGeneration"
    assert not any(p.requires_grad for p in model.parameters()) and not model.training
    assert (model_dir / "model.safetensors").is_file()
    with pytest.raises(ValueError, match="hidden_size=128"):
        load_vlm(model_dir, tok_dir, hidden_size=128)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        vlm_dirs(VlmConfig(path=str(model_dir.parent / "nowhere")), {})


def _captioner(art, r=4, seed=0):
    from stages.nn.projector import Projector
    from stages.vlm.captioner import RadarCaptioner
    from stages.vlm.loading import load_vlm
    from stages.vlm.lora import add_lora

    torch.manual_seed(seed)
    model, tok = load_vlm(art.file("model"), art.file("tokenizer"))
    lm = add_lora(model, r=r)
    return RadarCaptioner(lm, Projector(512, 64), tok, "json", 4), tok


def test_lora_only_on_language_q_k(tiny_vlm):
    cap, _ = _captioner(tiny_vlm[3])
    lora_modules = {n.rsplit(".lora_", 1)[0] for n, p in cap.lm.named_parameters()
                    if p.requires_grad}
    assert lora_modules == {f"base_model.model.model.language_model.layers.{i}.self_attn.{m}"
                            for i in range(2) for m in ("q_proj", "k_proj")}
    frozen = [n for n, p in cap.lm.named_parameters() if not p.requires_grad]
    assert any("visual" in n for n in frozen) and any("v_proj" in n for n in frozen)


def test_labels_cover_caption_tokens_only(tiny_vlm):
    from stages.vlm.prompts import build_inputs, target_ids

    cap, tok = _captioner(tiny_vlm[3])
    targets = [target_ids(tok, '{"objects":[]}'), target_ids(tok, "x")]
    radar = torch.randn(2, 4, 64)
    b = build_inputs(cap.lm, cap.prompt, radar, targets, cap.pad_id, cap.image_pad_id)
    for i, t in enumerate(targets):
        supervised = b["labels"][i][b["labels"][i] != -100].tolist()
        assert supervised == t and t[-1] == tok.eos_token_id
        # the prompt and radar slots are present, unsupervised and attended
        assert int(b["attention_mask"][i].sum()) == len(cap.prompt) + len(t)
    # radar tokens land in the image slot, left padding is masked, positions skip padding
    slot = b["inputs_embeds"][1][b["attention_mask"][1].bool()][cap.prompt.index(cap.image_pad_id):][:4]
    assert torch.allclose(slot, radar[1])
    assert b["attention_mask"][1, 0] == 0 and b["position_ids"][1][b["attention_mask"][1].bool()][0] == 0


@pytest.mark.parametrize("caption, words", [
    ('{"count":2,"objects":[{"class":"pedestrian group","azimuth_deg":-3,"range_m":12},'
     '{"class":"sedan","azimuth_deg":20,"range_m":41}]}', ["pedestrian group", "sedan"]),
    ("There are 3 objects: two trucks to the left at 12 m, then a sedan ahead at 30 m.",
     ["trucks", "sedan"]),
])
def test_class_targets_mark_the_class_words_only(tiny_vlm, caption, words):
    from stages.vlm.prompts import class_targets, target_ids

    tok = _captioner(tiny_vlm[3])[1]
    ids, mask = class_targets(tok, caption)
    assert ids == target_ids(tok, caption)                   # the ids training supervises
    assert len(mask) == len(ids) and not mask[-1]            # the end-of-turn id is no class
    runs, run = [], []
    for i, m in zip(ids, mask):
        if m:
            run.append(i)
        elif run:
            runs, run = runs + [run], []
    assert [tok.decode(r).strip(' "') for r in runs] == words  # not the JSON key "class"


def test_weighted_caption_loss(tiny_vlm):
    """Weights 1 give the model's own loss; a weight on one token alone gives that token's
    cross-entropy, computed here from the logits independently."""
    from stages.vlm.prompts import build_inputs, target_ids

    cap, tok = _captioner(tiny_vlm[3])
    _, _, records, _ = tiny_vlm
    targets = [target_ids(tok, r["json"]) for r in records[:3]]
    feats = torch.randn(3, 4, 512)
    with torch.no_grad():
        plain = cap(feats, targets)
        ones = cap(feats, targets, [[1.0] * len(t) for t in targets])
        twos = cap(feats, targets, [[2.0] * len(t) for t in targets])
        assert torch.allclose(plain, ones, atol=1e-6) and torch.allclose(ones, twos, atol=1e-6)
        one_hot = [[0.0] * len(t) for t in targets]
        one_hot[1][2] = 1.0
        single = cap(feats, targets, one_hot)
        b = build_inputs(cap.lm, cap.prompt, cap.tokens(feats), targets, cap.pad_id,
                         cap.image_pad_id)
        logits = cap.lm(**{k: v for k, v in b.items() if k != "labels"}).logits
        pos = b["labels"].shape[1] - len(targets[1]) + 2       # the token's place in row 1
        expected = -logits[1, pos - 1].log_softmax(-1)[targets[1][2]]
        assert torch.allclose(single, expected, atol=1e-5)
        assert not torch.allclose(single, plain, atol=1e-3)


def test_finetune_step_decreases_loss(tiny_vlm):
    from stages.vlm.prompts import target_ids

    cap, tok = _captioner(tiny_vlm[3])
    _, _, records, _ = tiny_vlm
    targets = [target_ids(tok, r["json"]) for r in records[:8]]
    feats = torch.randn(8, 4, 512)
    params = [p for p in cap.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=3e-3)
    first = None
    for _ in range(8):
        loss = cap(feats, targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    assert cap(feats, targets).item() < first


def test_batched_greedy_equals_unbatched(tiny_vlm):
    """Rows of different lengths (left padding) decode exactly as they do alone."""
    from stages.vlm.generate import greedy
    from stages.vlm.prompts import build_inputs, target_ids

    cap, tok = _captioner(tiny_vlm[3])
    with torch.no_grad():  # make the adapters non-trivial (B is zero-initialised)
        for n, p in cap.lm.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    cap.eval()
    records = tiny_vlm[2]
    # teacher-forced caption beginnings of different lengths extend the prompts unequally
    heads = [target_ids(tok, r["json"])[:k] for r, k in zip(records, (3, 9, 1, 6, 14))]
    radar = cap.projector(torch.randn(5, 4, 512))

    def run(rows):
        b = build_inputs(cap.lm, cap.prompt, radar[rows], [heads[i] for i in rows], cap.pad_id,
                         cap.image_pad_id)
        return greedy(cap.lm, b["inputs_embeds"], b["attention_mask"], 12, cap.eos_id)

    with torch.no_grad():
        batched = run(list(range(5)))
        single = [run([i])[0] for i in range(5)]
    assert batched == single
    assert all(len(r) <= 12 for r in batched)
    assert len({tuple(r) for r in batched}) > 1


@pytest.mark.parametrize("precision,inner", [("float32", torch.float32),
                                             ("bfloat16", torch.bfloat16)])
def test_trainable_encoder_precision_autocasts_only_the_encoder(tiny_vlm, precision, inner):
    """finetune.encoder_precision (decision 0202): the end-to-end encoder runs under bf16
    autocast when asked, its tokens reach the projector in fp32 and gradients reach it."""
    from stages.nn.projector import Projector
    from stages.vlm.captioner import RadarCaptioner

    seen = []

    class Encoder(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(8, 512)

        def forward(self, x):
            y = self.lin(x)
            seen.append(y.dtype)
            return y

    base, tok = _captioner(tiny_vlm[3])
    enc = Encoder()
    cap = RadarCaptioner(base.lm, Projector(512, 64), tok, "json", 4, enc, precision)
    tokens = cap.tokens(torch.randn(2, 4, 8))
    with torch.autocast("cpu", dtype=torch.bfloat16):  # the LM's autocast (decision 0238)
        cap.tokens(torch.randn(2, 4, 8))
    assert seen == [inner, inner] and tokens.dtype == torch.float32
    tokens.sum().backward()
    assert enc.lin.weight.grad is not None and torch.isfinite(enc.lin.weight.grad).all()


def test_attention_kernel_follows_the_precision(monkeypatch):
    """Decision 0238: eager attention under bf16 on a CPU (torch's fused CPU kernel is slower in
    bf16 than in fp32); transformers' sdpa in fp32 and on a GPU; `auto` resolves first."""
    from stages.training import precision

    assert precision.attention("bfloat16", "cpu") == "eager"
    assert precision.attention("float32", "cpu") == "sdpa"
    assert precision.attention("bfloat16", "cuda") == "sdpa"
    for has, kernel in ((True, "eager"), (False, "sdpa")):
        monkeypatch.setattr(precision, "cpu_has_bf16", lambda has=has: has)
        assert precision.attention("auto", torch.device("cpu")) == kernel


def test_eager_attention_gives_the_sdpa_loss(tiny_vlm):
    """The loading path honours `attention`, and the two kernels compute the same function:
    equal fp32 losses; under bf16 autocast the eager loss stays within bf16's rounding."""
    from stages.vlm.loading import load_vlm
    from stages.vlm.prompts import build_inputs, prompt_ids, target_ids

    art, records = tiny_vlm[3], tiny_vlm[2]
    losses = {}
    for kernel in ("sdpa", "eager"):
        model, tok = load_vlm(art.file("model"), art.file("tokenizer"), attention=kernel)
        assert model.config._attn_implementation == kernel
        torch.manual_seed(0)
        radar = torch.randn(len(records[:6]), 4, 64)
        batch = build_inputs(model, prompt_ids(tok, "json", 4), radar,
                             [target_ids(tok, r["json"]) for r in records[:6]],
                             tok.pad_token_id, tok.convert_tokens_to_ids("<|image_pad|>"))
        with torch.no_grad():
            losses[kernel] = float(model(**batch, use_cache=False).loss)
            if kernel == "eager":
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    losses["eager-bf16"] = float(model(**batch, use_cache=False).loss)
    assert losses["eager"] == pytest.approx(losses["sdpa"], abs=1e-5)
    assert losses["eager-bf16"] == pytest.approx(losses["sdpa"], rel=0.03)
    assert losses["eager-bf16"] != losses["eager"]  # autocast did run the matmuls in bf16


def test_projector_runs_in_fp32_under_autocast(tiny_vlm):
    """Decision 0238: Stage 2 trains under bf16 autocast, but the projector reads the head's
    numeric statements (range, azimuth) in fp32, exactly as `decode` projects them."""
    cap, _ = _captioner(tiny_vlm[3])
    features = torch.randn(3, 4, 512) * 40
    expected = cap.projector(features)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        tokens = cap.tokens(features)
        rounded = cap.projector(features)
    assert tokens.dtype == torch.float32 and torch.equal(tokens, expected)
    assert rounded.dtype == torch.bfloat16  # what it would be without the guard


def test_lm_prior_trains_under_bf16(tmp_path):
    """`lm_prior.precision: bfloat16` trains under autocast with eager attention, records what
    it ran in, and saves fp32 weights that load through the real path."""
    from stage2_synth import captions_artifact

    from schemas.captions import CaptionsConfig
    from schemas.lm_prior import LmPriorConfig
    from stages import lm_prior
    from stages.vlm.loading import load_vlm

    cap, _ = captions_artifact(tmp_path / "captions", 24, 8, "json")
    cfg = LmPriorConfig(steps=4, vocab_size=384, layers=1, batch_size=8, vision=False,
                        precision="bfloat16")
    out = lm_prior.run(cfg, {"captions": cap}, tmp_path / "lm", tmp_path / "scratch",
                       vlm=VlmConfig(hidden_size=64), captions=CaptionsConfig())
    assert out["precision_used"] == "bfloat16"
    assert all(map(math.isfinite, (out["metrics"]["loss_first"], out["metrics"]["loss_final"])))
    model, _ = load_vlm(tmp_path / "lm" / "model", tmp_path / "lm" / "tokenizer")
    assert {p.dtype for p in model.parameters()} == {torch.float32}


def test_decode_encodes_in_the_precision_the_encoder_was_trained_in():
    """Decision 0238: decode's real and swap-test inputs are encoded alike, by the encoder kind."""
    from stages.decode import encoding_precision

    assert encoding_precision({"encoder": "radar"}, "bfloat16") == "bfloat16"
    assert encoding_precision({"encoder": "radar_detections"}, "bfloat16") == "float32"
    for enc in ("camera", "radar_scratch", "radar_tuned"):
        assert encoding_precision({"encoder": enc, "encoder_precision": "bfloat16"},
                                  "float32") == "bfloat16"
        assert encoding_precision({"encoder": enc}, "bfloat16") == "float32"  # older artifacts


def test_stage2_lm_precision_is_the_encoders_own_unless_set():
    """Decision 0240: the LM trains in bf16 (`auto`) only for the encoders judged so on val; the
    encoders trained end to end keep fp32; a set value wins; decode follows what was trained."""
    from schemas.finetune import FinetuneConfig
    from stages.decode import lm_precision
    from stages.training.precision import resolve

    assert FinetuneConfig().precision == "auto"  # radar_detections, the default
    assert FinetuneConfig(encoder="radar").precision == "auto"
    for enc in ("camera", "radar_scratch", "radar_tuned"):
        assert FinetuneConfig(encoder=enc).precision == "float32"
        assert FinetuneConfig(encoder=enc, precision="auto").precision == "auto"
    assert FinetuneConfig(encoder="radar", precision="float32").precision == "float32"
    # the validated config (the recipe key) holds the value trained with
    assert FinetuneConfig(encoder="camera").model_dump()["precision"] == "float32"

    assert lm_precision("auto", "float32", "cpu") == "float32"
    assert lm_precision("auto", "bfloat16", "cpu") == resolve("auto", "cpu")
    assert lm_precision("auto", None, "cpu") == resolve("auto", "cpu")  # older artifacts
    assert lm_precision("bfloat16", "float32", "cpu") == "bfloat16"
    assert lm_precision("float32", "bfloat16", "cpu") == "float32"

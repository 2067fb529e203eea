"""The one check that needs a GPU, ready to run: the paper profile's three hot loops at their
real sizes, with random weights (no checkpoint needed), in a few minutes on one GPU.

    python bench/gpu_check.py            # on a GPU: full geometry, Qwen2.5-VL-3B config, bf16
    python bench/gpu_check.py --tiny     # anywhere: the same code paths at toy sizes (CPU test)

1. Stage 1 step (the `align` loop: radar encoder → projector → alignment head, MSE + cosine,
   AdamW, fp32 as the stage runs it) at full geometry [C, 256, 107], C = 5 and 66, batch 32
   (align.batch_size of the paper profile), 16 tokens.
2. Stage 2 step (the `finetune` loop: `RadarCaptioner` = projector + Qwen2.5-VL-3B with rank-16
   LoRA on language q/k, bf16 weights under bf16 autocast, gradient checkpointing, AdamW on LoRA
   + projector), batch 8 (finetune.batch_size), a 4-object JSON caption's length.
3. One batched greedy decode (the `decode` loop: left-padded batch of 32, KV cache, 128 new
   tokens; random weights never emit the end token, so every step runs: the worst case).
Each is timed after one untimed warm-up. Prints ONE JSON line: seconds per step, frames/s,
training and decode tokens/s, peak GPU memory per part, device name, total wall time.
Budget by design ≤ 8 min on one H100 (model build ~10 s, each timed part seconds).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

FULL = {"range": 256, "azimuth": 107, "align_batch": 32, "ft_batch": 8, "decode_batch": 32,
        "new_tokens": 128, "caption": 88, "teacher_dim": 768, "hidden": 2048}
TINY = {"range": 32, "azimuth": 15, "align_batch": 2, "ft_batch": 2, "decode_batch": 2,
        "new_tokens": 4, "caption": 12, "teacher_dim": 16, "hidden": 64}


def _sync(dev) -> None:
    import torch

    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _peak_reset(dev) -> None:
    import torch

    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)


def _peak_gb(dev) -> float | None:
    import torch

    return round(torch.cuda.max_memory_allocated(dev) / 2**30, 2) if dev.type == "cuda" else None


def timed(fn, dev) -> float:
    """Seconds of one call of `fn` after an untimed warm-up call."""
    fn()
    _sync(dev)
    t0 = time.perf_counter()
    fn()
    _sync(dev)
    return time.perf_counter() - t0


def stage1(channels: int, size: dict, dev) -> dict:
    import torch

    from stages.align import alignment_loss, build_model

    model = build_model({
        "encoder": {"in_channels": channels, "pool": "avg", "grid": [4, 4], "n_queries": 16,
                    "input_shape": [size["range"], size["azimuth"]], "output_stride": 32},
        "projector": {"in_dim": 512, "hidden": size["hidden"], "output_norm": "layernorm"},
        "head": {"hidden": size["hidden"], "teacher_dim": size["teacher_dim"]}}).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.01)
    b = size["align_batch"]
    x = torch.randn(b, channels, size["range"], size["azimuth"], device=dev)
    y = torch.randn(b, 16, size["teacher_dim"], device=dev)
    model.train()

    def step():
        loss = alignment_loss(model(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if not torch.isfinite(loss):
            raise FloatingPointError(f"Stage 1 loss {loss.item()}")

    _peak_reset(dev)
    s = timed(step, dev)
    return {"seconds_per_step": round(s, 4), "frames_per_s": round(b / s, 1),
            "peak_gb": _peak_gb(dev)}


def build_captioner(tiny: bool, size: dict, dev, workdir: Path):
    """RadarCaptioner at the exact 3B config (random bf16 weights, built on the device) with the
    pipeline's LoRA and projector; a locally trained tokenizer gives the prompt layout."""
    import torch
    from transformers import Qwen2_5_VLForConditionalGeneration

    from stages.nn.projector import Projector
    from stages.vlm.captioner import RadarCaptioner
    from stages.vlm.configs import qwen25_vl_3b_config, small_config
    from stages.vlm.lora import add_lora
    from stages.vlm.prompts import SCHEMA_PROMPTS
    from stages.vlm.tokenizer import special_ids, train_tokenizer

    texts = list(SCHEMA_PROMPTS.values()) + [
        '{"objects":[{"class":"sedan","azimuth_deg":-9,"range_m":13}]}'] * 4
    tok = train_tokenizer(texts, workdir / "tokenizer", vocab_size=300)
    if tiny:
        config, dtype = small_config(len(tok), size["hidden"], 2, 2, 1,
                                     token_ids=special_ids(tok)), torch.float32
    else:
        config, dtype = qwen25_vl_3b_config(), torch.bfloat16
    torch.manual_seed(0)
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        with dev:
            model = Qwen2_5_VLForConditionalGeneration(config)
    finally:
        torch.set_default_dtype(previous)
    model.requires_grad_(False)
    model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    lm = add_lora(model, 16)
    projector = Projector(512, size["hidden"], "layernorm").to(dev)
    cap = RadarCaptioner(lm, projector, tok, "json", 16).to(dev)
    return cap, tok, dtype


def stage2(cap, dtype, size: dict, dev) -> dict:
    import contextlib

    import torch

    vocab = cap.lm.get_input_embeddings().weight.shape[0]
    gen = torch.Generator().manual_seed(0)
    b, n = size["ft_batch"], size["caption"]
    targets = [torch.randint(10, min(vocab, 250), (n,), generator=gen).tolist() + [cap.eos_id]
               for _ in range(b)]
    feats = torch.randn(b, 16, 512, device=dev)
    params = [p for p in cap.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=2e-4, weight_decay=0.0)
    autocast = (torch.autocast(dev.type, dtype=dtype) if dtype != torch.float32
                else contextlib.nullcontext())
    cap.train()

    def step():
        with autocast:
            loss = cap(feats, targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        if not torch.isfinite(loss):
            raise FloatingPointError(f"Stage 2 loss {loss.item()}")

    _peak_reset(dev)
    s = timed(step, dev)
    tokens = b * (len(cap.prompt) + n + 1)
    return {"seconds_per_step": round(s, 4), "train_tokens_per_s": round(tokens / s, 1),
            "sequence_length": len(cap.prompt) + n + 1, "batch": b,
            "trainable_params": sum(p.numel() for p in params), "peak_gb": _peak_gb(dev)}


def decode(cap, size: dict, dev) -> dict:
    import torch

    cap.eval()
    b, new = size["decode_batch"], size["new_tokens"]
    with torch.no_grad():
        radar = cap.projector(torch.randn(b, 16, 512, device=dev))
    out: dict = {}

    def run():
        out["ids"] = cap.generate(radar, new)

    _peak_reset(dev)
    s = timed(run, dev)
    generated = sum(len(r) for r in out["ids"])
    return {"seconds": round(s, 3), "batch": b, "new_tokens": new,
            "decode_tokens_per_s": round(generated / s, 1), "peak_gb": _peak_gb(dev)}


def main(argv: list[str] | None = None) -> dict:
    import tempfile

    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiny", action="store_true", help="toy sizes, any device (CPU test)")
    ap.add_argument("--device", default=None, help="default: cuda if available, else cpu")
    a = ap.parse_args(argv)
    dev = torch.device(a.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if not a.tiny and dev.type != "cuda":
        raise SystemExit("gpu_check: no GPU (torch.cuda.is_available() is False); "
                         "--tiny runs the same code at toy sizes on the CPU")
    size = TINY if a.tiny else FULL
    if dev.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        torch.backends.cudnn.benchmark = True
    t0 = time.perf_counter()
    result = {"device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
              "config": "tiny" if a.tiny else "paper (Qwen2.5-VL-3B, full geometry, bf16)",
              "torch": torch.__version__}
    for c in (5, 66):
        result[f"stage1_{c}ch"] = stage1(c, size, dev)
    with tempfile.TemporaryDirectory(prefix="gpu-check-") as tmp:
        t_build = time.perf_counter()
        cap, _, dtype = build_captioner(a.tiny, size, dev, Path(tmp))
        result["build_seconds"] = round(time.perf_counter() - t_build, 1)
        result["stage2"] = stage2(cap, dtype, size, dev)
        result["decode"] = decode(cap, size, dev)
    parts = ("stage1_5ch", "stage1_66ch", "stage2", "decode")
    result["peak_gb"] = max(result[k]["peak_gb"] for k in parts) if dev.type == "cuda" else None
    result["wall_seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()

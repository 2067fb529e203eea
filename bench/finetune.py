"""Stage 2 throughput: training tokens/s and greedy decode captions/s, in fp32 and under bf16
autocast (decision 0201), with the achieved GFLOP/s as a fraction of this machine's bf16 matmul
peak measured in the same run.

    python bench/finetune.py                 # demo-size LM on this CPU, fp32 then bf16
    python bench/finetune.py --paper-3b      # one timed training step at the exact
                                             # Qwen2.5-VL-3B config, random weights (GPU)

Random token ids stand in for captions (throughput does not depend on their content); the
sequence layout, LoRA placement, projector and loss are the pipeline's own.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout


def build(args, precision: str = "float32"):
    import torch
    from transformers import Qwen2_5_VLForConditionalGeneration

    from stages.nn.projector import Projector
    from stages.training.precision import attention
    from stages.vlm.configs import qwen25_vl_3b_config, small_config
    from stages.vlm.lora import add_lora

    if args.paper_3b:
        config, hidden = qwen25_vl_3b_config(), 2048
        dtype = torch.bfloat16
    else:
        config, hidden = small_config(args.vocab, args.hidden, args.layers), args.hidden
        dtype = torch.float32
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with dev:  # the attention kernel the stages pick for this precision (decision 0238)
        model = Qwen2_5_VLForConditionalGeneration._from_config(
            config, attn_implementation=args.attention or attention(precision, dev)).to(dtype)
    if args.paper_3b:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    lm = add_lora(model, r=16, modules=args.lora_modules)
    projector = Projector(512, hidden).to(dev)
    return lm, projector, dev, dtype


def main() -> None:
    from schemas.decode import DecodeConfig

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--paper-3b", action="store_true")
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--layers", type=int, default=4)
    p.add_argument("--vocab", type=int, default=512)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--tokens", type=int, default=16, help="radar tokens per frame")
    p.add_argument("--prompt", type=int, default=40, help="prompt ids besides the radar tokens")
    p.add_argument("--caption", type=int, default=70, help="caption ids per frame")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--decode-frames", type=int, default=128)
    p.add_argument("--decode-batch", type=int, default=DecodeConfig().batch_size,
                   help="captions per greedy loop (default: decode.batch_size's)")
    p.add_argument("--max-new-tokens", type=int, default=70)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--attention", choices=["sdpa", "eager"], default=None,
                   help="attention kernel (default: the stages' choice for the precision)")
    p.add_argument("--lora-modules", choices=["qk", "attention", "all"], default="all",
                   help="LoRA placement (default: radar_detections' own, decision 0227)")
    p.add_argument("--precision", choices=["float32", "bfloat16", "both"], default="both",
                   help="autocast of the demo-size LM (the 3B config always runs in bf16)")
    args = p.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.paper_3b:
        print(json.dumps(run(args, "bfloat16"), indent=1))
        return
    from stages.training.precision import matmul_peak_gflops

    peak = matmul_peak_gflops("bfloat16")
    results = []
    for precision in (["float32", "bfloat16"] if args.precision == "both" else [args.precision]):
        r = run(args, precision)
        r["bf16_matmul_peak_gflops"] = round(peak, 1)
        r["fraction_of_bf16_peak"] = round(r["train_gflops"] / peak, 4)
        print(json.dumps(r), flush=True)
        results.append(r)
    if len(results) == 2:
        f32, b16 = results
        print(json.dumps({"bf16_vs_fp32_train_steps": round(f32["train_step_s"] / b16["train_step_s"], 2),
                          "bf16_vs_fp32_decode": round(b16["decode_captions_per_s"]
                                                       / f32["decode_captions_per_s"], 2)}))


def run(args, precision: str) -> dict:
    import torch

    from stages.training.precision import autocast as precision_autocast
    from stages.vlm.generate import greedy
    from stages.vlm.prompts import build_inputs

    torch.manual_seed(0)
    lm, projector, dev, dtype = build(args, precision)
    vocab = lm.get_input_embeddings().weight.shape[0]
    pad, image_pad = 0, 1
    prompt = torch.randint(3, vocab, (args.prompt,)).tolist()
    prompt = prompt[:4] + [image_pad] * args.tokens + prompt[4:]
    params = [q for q in [*lm.parameters(), *projector.parameters()] if q.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    if dtype != torch.float32:  # the 3B config is loaded in bf16
        autocast = torch.autocast(dev.type, dtype=dtype)
    else:
        autocast = precision_autocast(precision, dev)
    lm.train()

    def step():
        feats = torch.randn(args.batch, args.tokens, 512, device=dev)
        targets = torch.randint(3, vocab, (args.batch, args.caption)).tolist()
        with autocast:
            batch = build_inputs(lm, prompt, projector(feats), targets, pad, image_pad)
            loss = lm(**batch, use_cache=False).loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # forward + backward of one step
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    train_s = (time.perf_counter() - t0) / args.steps
    result = {"device": torch.cuda.get_device_name() if dev.type == "cuda" else "cpu",
              "threads": torch.get_num_threads(), "config": "qwen2.5-vl-3b" if args.paper_3b
              else f"small(h={args.hidden}, layers={args.layers}, vocab={args.vocab})",
              "precision": precision, "attention": lm.config._attn_implementation, "batch": args.batch, "seq_len": len(prompt) + args.caption,
              "train_step_s": train_s,
              "train_gflops": counter.get_total_flops() / train_s / 1e9,
              "train_tokens_per_s": args.batch * (len(prompt) + args.caption) / train_s}
    if dev.type == "cuda":
        result["peak_gpu_mem_gib"] = torch.cuda.max_memory_allocated() / 2**30

    if not args.paper_3b:
        lm = lm.merge_and_unload().eval()   # as `decode` runs it (decision 0234)
        feats = torch.randn(args.decode_frames, args.tokens, 512, device=dev)
        t0 = time.perf_counter()
        n_tokens = 0
        step = args.decode_batch
        with torch.no_grad(), autocast:
            for s in range(0, args.decode_frames, step):
                b = build_inputs(lm, prompt, projector(feats[s:s + step]), None, pad, image_pad)
                # eos = -1: never stops early, so every caption is max_new_tokens long
                rows = greedy(lm, b["inputs_embeds"], b["attention_mask"], args.max_new_tokens, -1)
                n_tokens += sum(map(len, rows))
        dec_s = time.perf_counter() - t0
        result.update({"decode_captions_per_s": args.decode_frames / dec_s,
                       "decode_tokens_per_s": n_tokens / dec_s,
                       "max_new_tokens": args.max_new_tokens, "decode_batch": step})
    return result


if __name__ == "__main__":
    main()

"""Can Stage 2 write a position it is handed? The demo captioner trained on oracle tokens
(decision 0232).

Every captioner with the frozen Stage-1 encoder writes 0° (decisions 0214, 0217, 0230): its
tokens hold some position, and the frozen LM with LoRA and the projector does not read it out.
This asks the question from the other side. It trains Stage 2 exactly as `finetune` does (the
same LM, LoRA, projector init, epochs and captions) on tokens that *state* each GT caption
object: token k carries object k of the caption (its class, its azimuth in 5° bins and its range
in 5 m bins, each a fixed random direction in the encoder's token width, scaled to the real
tokens' norm); the other tokens are zero. A captioner that cannot write the azimuth from these
cannot write it from any encoder's tokens in the demo's Stage 2 budget.

Prints one JSON line: the val caption F1, range and azimuth MAE of the oracle captioner (greedy,
as `decode`), the share of written objects at 0°, the same figures for the real captioner's val
captions in the store (the config's `decode` artifact, when present), and the val GT median
azimuth and range written for every object (a constant).

Only val is read. Usage: python bench/oracle_tokens.py --store DIR [-s key=value ...]
[--azimuth linear] [--layout grid]
  --azimuth linear  the azimuth as one direction scaled by its value, not bins
  --layout grid     each object in the token of its cell of the 4 x 4 range-azimuth grid (the
                    real tokens' layout), not token k = caption object k
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

AZ_BIN, RANGE_BIN = 5.0, 5.0
GRID_RANGE_M, GRID_AZIMUTH_DEG = 80.0, 53.0    # the field the encoder's grid covers


def grid_cell(range_m: float, azimuth_deg: float, t: int) -> int:
    """The token of a square grid of `t` cells (range rows, azimuth columns, row-major, as the
    encoder's pooled map is flattened) that holds (range, azimuth) of the demo's field: range
    0 to `GRID_RANGE_M`, azimuth +`GRID_AZIMUTH_DEG` (column 0) to -`GRID_AZIMUTH_DEG`."""
    side = int(round(math.sqrt(t)))
    row = min(side - 1, max(0, int(range_m / GRID_RANGE_M * side)))
    col = min(side - 1, max(0, int((GRID_AZIMUTH_DEG - azimuth_deg) / (2 * GRID_AZIMUTH_DEG)
                                   * side)))
    return row * side + col


def oracle_tokens(captions: list[str], shape: tuple, norm: float, top_k: int, azimuth: str,
                  layout: str = "slots", seed: int = 0):
    """(N, T, D) tokens stating each caption's objects (see the module docstring); `layout`
    `grid`: each object's statement in the token of its grid cell (`grid_cell`; objects
    sharing a cell summed), so a reader must find the object by content, as in real tokens."""
    import torch

    from stages.captioning import parse
    from stages.captioning.vocab import WORD_ID

    n, t, d = shape
    g = torch.Generator().manual_seed(seed)

    def directions(k):
        v = torch.randn(k, d, generator=g)
        return v / v.norm(dim=1, keepdim=True)

    az_dirs, rng_dirs = directions(64), directions(64)
    cls_dirs, slot_dirs = directions(len(WORD_ID) + 1), directions(t)
    az_axis = directions(1)[0]
    out = torch.zeros(n, t, d)
    for i, text in enumerate(captions):
        for k, o in enumerate(parse.parse(text, "json", top_k).objects[:t]):
            v = cls_dirs[WORD_ID[o.cls]] + (slot_dirs[k] if layout == "slots" else 0)
            if o.azimuth_deg is not None:
                if azimuth == "bins":
                    v = v + az_dirs[int(math.floor((o.azimuth_deg + 60) / AZ_BIN))]
                else:
                    v = v + az_axis * (o.azimuth_deg / 20.0)
            if o.range_m is not None:
                v = v + rng_dirs[min(63, int(o.range_m // RANGE_BIN))]
            if layout == "slots":
                out[i, k] = v / v.norm() * norm
            else:
                out[i, grid_cell(o.range_m or 0.0, o.azimuth_deg or 0.0, t)] += v
    if layout == "grid":
        size = out.norm(dim=-1, keepdim=True)
        out = torch.where(size > 0, out / size.clamp_min(1e-12) * norm, out)
    return out


def scores(gt_texts: list[str], texts: list[str], top_k: int) -> dict:
    import numpy as np

    from stages.captioning import metrics, parse

    gt = [parse.parse(t, "json", top_k).objects for t in gt_texts]
    pred = [parse.parse(t, "json", top_k).objects for t in texts]
    s = metrics.summarise(metrics.frame_stats(gt, pred))
    az = [o.azimuth_deg for p in pred for o in p if o.azimuth_deg is not None]
    return {"f1": s["f1"], "range_mae": s["range_mae"], "azimuth_mae": s["azimuth_mae"],
            "written": len(az), "share_at_0deg": round(float(np.mean(np.abs(az) < 2.5)), 3)
            if az else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("-s", dest="sets", action="append", default=[], help="config override")
    ap.add_argument("--azimuth", choices=("bins", "linear"), default="bins")
    ap.add_argument("--layout", choices=("slots", "grid"), default="slots")
    args = ap.parse_args()

    import numpy as np
    from safetensors.torch import load_file, save_file

    from pipeline.api import Pipeline
    from schemas.decode import DecodeConfig
    from stages import decode, finetune
    from stages.training.checkpoint import load_align
    from stages.vlm.captioner import RadarCaptioner
    from stages.vlm.loading import load_vlm
    from stages.vlm.lora import load_adapter

    # the paper's Stage 2 on the frozen Stage-1 tokens (LoRA q/k, 4 epochs unless -s says
    # otherwise): the demo default reads the detection head instead (decision 0233)
    pipe = Pipeline(overrides=["finetune.encoder=radar", *args.sets], store=args.store)
    cfg = pipe.loaded.config
    if cfg.finetune.encoder != "radar" or cfg.captions.format != "json":
        raise SystemExit("oracle_tokens needs finetune.encoder=radar and captions.format=json")
    top_k = cfg.captions.top_k
    inputs = pipe.stage_inputs("finetune")
    with tempfile.TemporaryDirectory() as tmp:
        out, scratch = Path(tmp, "out"), Path(tmp, "scratch")
        out.mkdir()
        job = finetune.prepare_job(cfg.finetune, inputs, out, scratch, cfg.vlm, cfg.captions,
                                   cfg.detect_predict)
        for prefix in ("", "val_"):
            path = job[f"{prefix}features"]
            feats = load_file(path)
            real = feats["tokens"]
            norm = float(real.norm(dim=-1).mean())
            feats["tokens"] = oracle_tokens(job[f"{prefix}captions"], tuple(real.shape), norm,
                                            top_k, args.azimuth, args.layout).to(real.dtype)
            save_file(feats, path)
        result = finetune.train_job(job)
        model, tok = load_vlm(Path(job["model_dir"]), Path(job["tokenizer_dir"]),
                              cfg.vlm.dtype, cfg.vlm.hidden_size)
        lm = load_adapter(model, str(out / "adapter"))
        _, projector, _ = load_align(inputs["align"].path)
        projector.load_state_dict(load_file(str(out / "projector.safetensors")))
        val_tokens = load_file(job["val_features"])["tokens"]
        captioner = RadarCaptioner(lm, projector, tok, job["format"], val_tokens.shape[1]).eval()
        dcfg = DecodeConfig(**cfg.decode.model_dump())
        texts = decode.generate(captioner, tok, decode.project(captioner, val_tokens, 64), dcfg,
                                "oracle val", dcfg.precision)
    gt = job["val_captions"]
    row = {"azimuth_code": args.azimuth, "layout": args.layout, "val_loss_best": result["metrics"].get("val_loss_best"),
           "oracle": scores(gt, texts, top_k), "examples": texts[:3], "gt_examples": gt[:3]}
    if pipe.store.has("decode", pipe.key("decode")):
        dec = pipe.store.load("decode", pipe.key("decode"))
        by_id = {}
        for line in dec.file("predictions.jsonl").read_text().splitlines():
            r = json.loads(line)
            by_id.setdefault(r["frame_id"], r["text"])
        ids = job["val_frame_ids"]
        if all(f in by_id for f in ids):
            row["real_captioner"] = scores(gt, [by_id[f] for f in ids], top_k)
    from stages.captioning import parse

    objs = [o for t in gt for o in parse.parse(t, "json", top_k).objects]
    const_az = float(np.median([o.azimuth_deg for o in objs if o.azimuth_deg is not None]))
    const_r = float(np.median([o.range_m for o in objs if o.range_m is not None]))
    row["constant"] = {"azimuth_deg": const_az, "range_m": const_r, **scores(
        gt, [json.dumps({"count": len(parse.parse(t, "json", top_k).objects), "objects": [
            {"class": o.cls, "azimuth_deg": round(const_az), "range_m": round(const_r)}
            for o in parse.parse(t, "json", top_k).objects]}) for t in gt], top_k)}
    print(json.dumps(row))


if __name__ == "__main__":
    main()

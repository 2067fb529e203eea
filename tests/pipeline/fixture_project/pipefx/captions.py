"""Fixture captions: the top-k values per frame, rendered by helpers."""
import json

from .textutil import render


def run(cfg, inputs, out, scratch):
    from pipefx import helper  # imported inside the function on purpose (code-hash test)

    rows = [json.loads(x) for x in inputs["ingest"].file("frames.jsonl").read_text().splitlines()]
    caps = [render(helper.top(rows, cfg.top_k), cfg.format)]
    (out / "captions.jsonl").write_text("\n".join(caps) + "\n")
    return {"n_captions": len(caps)}

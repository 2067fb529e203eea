"""Fixture ingest: one JSON line per (sequence, frame)."""
import json


def run(cfg, inputs, out, scratch):
    lines = [json.dumps({"seq": s, "frame": f, "value": s * 10 + f})
             for s in cfg.sequences for f in range(cfg.frames)]
    (out / "frames.jsonl").write_text("\n".join(lines) + "\n")
    return {"n_frames": len(lines)}

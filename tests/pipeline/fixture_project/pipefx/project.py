"""Fixture partitioned stage: one partition per sequence."""
import hashlib
import json
import time


def _frames(inputs):
    rows = [json.loads(x) for x in inputs["ingest"].file("frames.jsonl").read_text().splitlines()]
    by_seq = {}
    for r in rows:
        by_seq.setdefault(str(r["seq"]), []).append(r)
    return by_seq


def partitions(cfg, inputs):
    return {seq: hashlib.sha256(json.dumps(rows).encode()).hexdigest()
            for seq, rows in _frames(inputs).items()}


def run_partition(cfg, inputs, name, out, scratch):
    time.sleep(cfg.delay_s)
    values = [r["value"] * cfg.scale for r in _frames(inputs)[name]]
    (out / "values.json").write_text(json.dumps(values))
    if cfg.chunks > 1:
        chunks = out / "data.zarr" / "c"
        chunks.mkdir(parents=True)
        for i in range(cfg.chunks):
            (chunks / str(i)).write_bytes(i.to_bytes(4, "little"))
    return {"sum": sum(values), "n": len(values)}


def finalize(cfg, inputs, parts, out):
    total = sum(summary["sum"] for _path, summary in parts.values())
    for name, (path, _summary) in parts.items():
        assert (path / "values.json").is_file(), name
    (out / "stats.json").write_text(json.dumps({"total": total}))
    return {"total": total}

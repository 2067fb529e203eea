"""Fixture score: reads both upstream artifacts; can be told to fail."""
import json


def run(cfg, inputs, out, scratch):
    if cfg.fail:
        raise RuntimeError("the fixture was told to fail")
    total = json.loads(inputs["project"].file("stats.json").read_text())["total"]
    extra = 0.0
    if cfg.predictions:
        extra = float(len(open(cfg.predictions).read()))
    (out / "scores.json").write_text(json.dumps({"score": total + extra}))
    return {"score": total + extra}

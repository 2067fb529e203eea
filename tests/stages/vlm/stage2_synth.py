"""Synthetic Stage 2 data for the tests: captions in the design's formats and encoder tokens that
carry the scene (so a model can learn radar-dependent captions)."""
from __future__ import annotations

import json
import random
from pathlib import Path

from artifacts.view import Artifact

CLASSES = ["sedan", "bus or truck", "pedestrian"]
SECTORS = ["far left", "left", "slightly left", "ahead", "slightly right", "right", "far right"]


def scene(rng: random.Random) -> list[dict]:
    objs = [{"class": rng.choice(CLASSES), "range_m": rng.randint(5, 60),
             "azimuth_deg": rng.randint(-50, 50)} for _ in range(rng.randint(0, 3))]
    return sorted(objs, key=lambda o: o["range_m"])


def render(objs: list[dict]) -> tuple[str, str]:
    js = json.dumps({"objects": [{"class": o["class"], "azimuth_deg": o["azimuth_deg"],
                                  "range_m": o["range_m"]} for o in objs]}, separators=(",", ":"))
    if not objs:
        return "There are no objects.", js
    parts = [f"a {o['class']} {SECTORS[min(6, int((53 - o['azimuth_deg']) / (106 / 7)))]} "
             f"at {o['range_m']} m" for o in objs]
    return f"There are {len(objs)} objects. Closest: " + ", ".join(parts) + ".", js


def captions_artifact(root: Path, n_train: int, n_test: int, fmt: str = "json",
                      seed: int = 0) -> tuple[Artifact, list[dict]]:
    rng = random.Random(seed)
    records = []
    for i in range(n_train + n_test):
        objs = scene(rng)
        prose, js = render(objs)
        records.append({"frame_id": f"{1 if i < n_train else 2}/{i:05d}", "seq": 1,
                        "split": "train" if i < n_train else "test", "weather": "normal",
                        "prose": prose, "json": js, "n_objects": len(objs), "objects": objs})
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "captions.jsonl", "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    art = Artifact("captions", "c" * 64, root,
                   {"outputs": {"format": fmt, "n_frames": len(records)}})
    return art, records


def encoder_tokens(records: list[dict], n_tokens: int = 4, dim: int = 512, seed: int = 0):
    """(N, n_tokens, dim) tokens: a fixed random code of the first object's class and count,
    plus noise, standing in for a frozen radar encoder's output."""
    import torch

    g = torch.Generator().manual_seed(seed)
    codes = torch.randn(len(CLASSES) + 1, n_tokens, dim, generator=g)
    count = torch.randn(4, n_tokens, dim, generator=g)
    out = torch.randn(len(records), n_tokens, dim, generator=g) * 0.1
    for i, r in enumerate(records):
        objs = r["objects"]
        out[i] += codes[CLASSES.index(objs[0]["class"]) if objs else len(CLASSES)]
        out[i] += count[len(objs)]
    return out


def align_artifact(root: Path, hidden: int, output_norm: str = "layernorm", seed: int = 0) -> Artifact:
    """A real `align` artifact layout (encoder.safetensors + config.json) with random weights."""
    import torch

    from stages.training.checkpoint import build_align_modules, save_align

    config = {"encoder": {"in_channels": 5, "pool": "avg", "grid": [2, 2], "n_queries": 32},
              "projector": {"in_dim": 512, "hidden": hidden, "output_norm": output_norm},
              "head": {"hidden": hidden, "teacher_dim": 32}}
    torch.manual_seed(seed)
    enc, proj, head = build_align_modules(config)
    root.mkdir(parents=True, exist_ok=True)
    save_align(root, enc, proj, head, config)
    return Artifact("align", "a" * 64, root, {"outputs": {"metrics": {}}})


def write_features(path: Path, tokens) -> None:
    """Pre-seed the frozen-encoder token cache that finetune/decode read from scratch."""
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({"tokens": tokens.contiguous()}, str(path))


def project_artifact(root: Path, records: list[dict], shape=(5, 16, 16), seed: int = 0) -> Artifact:
    """A `project` artifact (per-sequence radar.zarr + stats.json) for `records`' frames, with
    a blob per object in channel 0, so the swap test has real radar inputs to replace."""
    import numpy as np
    import zarr

    rng = np.random.default_rng(seed)
    by_seq: dict[str, list[dict]] = {}
    for r in records:
        by_seq.setdefault(r["frame_id"].split("/")[0], []).append(r)
    for seq, recs in by_seq.items():
        radar = rng.normal(0.0, 1.0, size=(len(recs), *shape)).astype(np.float32)
        for i, r in enumerate(recs):
            for o in r["objects"]:
                radar[i, 0, o["range_m"] * shape[1] // 64, (o["azimuth_deg"] + 53) * shape[2] // 107] += 4
        g = zarr.open_group(str(root / "parts" / seq / "radar.zarr"), mode="w")
        g.create_array("radar", shape=radar.shape, chunks=(8, *shape), dtype="float32",
                       dimension_names=["frame", "channel", "range", "azimuth"])[:] = radar
        g.create_array("frame_id", shape=(len(recs),), dtype=str,
                       dimension_names=["frame"])[:] = np.array([r["frame_id"] for r in recs])
    stats = {"channel": [f"ch{i}" for i in range(shape[0])], "mean": [0.0] * shape[0],
             "std": [1.0] * shape[0]}
    (root / "stats.json").write_text(json.dumps(stats))
    return Artifact("project", "p" * 64, root, {"outputs": {"channels": stats["channel"]}})


def camera_ingest_artifact(root: Path, records: list[dict], size=(24, 96)) -> Artifact:
    """An `ingest` artifact whose frames.jsonl points at stereo PNGs (left eye: one bright
    square per object, placed by azimuth and range) for the camera baseline."""
    import numpy as np
    from PIL import Image

    (root / "cam").mkdir(parents=True, exist_ok=True)
    h, w = size
    lines = []
    for r in records:
        img = np.zeros((h, w, 3), np.uint8)
        for o in r["objects"]:
            x = int((53 - o["azimuth_deg"]) / 106 * (w // 2 - 4))
            y = min(h - 4, o["range_m"] * h // 64)
            img[y:y + 4, x:x + 4] = (255, 64 * (1 + CLASSES.index(o["class"])), 0)
        path = root / "cam" / f"{r['frame_id'].replace('/', '_')}.png"
        Image.fromarray(img).save(path)
        lines.append(json.dumps({"frame_id": r["frame_id"], "split": r.get("split", "train"),
                                 "files": {"camera": str(path)}}))
    (root / "frames.jsonl").write_text("\n".join(lines) + "\n")
    return Artifact("ingest", "i" * 64, root, {"outputs": {"n_frames": len(records)}})

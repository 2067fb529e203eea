"""`decode`: batched greedy captions for the val and test splits, and the paper's swap test.

`predictions.jsonl` holds `{"frame_id", "text"}` per val and test frame (score picks its split:
val decides, test reports). With `swap_test`, the radar
input tensor is replaced by zeros (`predictions_zeros.jsonl`) and by N(0, 1) noise
(`predictions_noise.jsonl`), the inputs being standardised, and then run through the frozen
encoder and the trained projector as usual (the paper: "substituting zeros or random noise for
the radar tensor"; decision 0083). If the captions do not change, the model ignores the radar,
the failure mode the paper's output LayerNorm fixes. The camera baseline swaps its image.
"""
from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path

from artifacts.view import Artifact
from schemas.decode import DecodeConfig
from schemas.vlm import VlmConfig
from stages.common.progress import track
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `decode` reads (stages/common/inputs.py); the LM prior when the
    VLM is the demo one."""
    ingest: Annotated[Artifact, Reads("val", "test")]
    project: Annotated[Artifact, Reads("val", "test")]
    captions: Annotated[Artifact, Reads("val", "test")]
    align: Artifact
    finetune: Artifact
    lm_prior: NotRequired[Artifact]
    detect: NotRequired[Artifact]


def run(cfg: DecodeConfig, inputs: Inputs, out: Path, scratch: Path,
        vlm: VlmConfig) -> dict:
    from stages.training.data import bad_frames, usable
    from stages.vlm.data import caption_format, read_captions, split
    from stages.vlm.features import SUBSTITUTES, encode

    caps = inputs["captions"]
    fmt = caption_format(caps)
    records = read_captions(caps.file("captions.jsonl"), fmt)
    held = [r for s in dict.fromkeys(cfg.splits) for r in split(records, s)]
    if not held:
        raise ValueError(f"{caps.file('captions.jsonl')}: no captions of the split(s) "
                         f"{cfg.splits} (decode.splits)")
    frame_ids = [r["frame_id"] for r in held]
    # A val/test frame whose sensor input could not be read is not encoded: its prediction is
    # empty and says why (`no_input`), so score counts it as a frame without radar (decision 0160).
    from stages.vlm.encoders import SENSOR_OF_ENCODER

    sensor = SENSOR_OF_ENCODER[json.loads(inputs["finetune"].file("config.json").read_text())
                               ["encoder"]]
    bad = bad_frames(inputs, sensor)
    good, masked = usable(frame_ids, bad)
    if masked:
        print(f"decode: {len(masked)} of {len(frame_ids)} val/test frame(s) have no readable "
              f"{sensor} data: predicted empty", file=sys.stderr)
    if not good:
        raise ValueError(f"decode: none of the {len(frame_ids)} val/test frames has readable "
                         f"{sensor} data (project/teacher bad_frames)")
    from stages.vlm.sensors import device

    trained_in = json.loads(inputs["finetune"].file("config.json").read_text()).get("precision")
    precision = lm_precision(cfg.precision, trained_in, device())
    captioner, tok, encoder, frames, encoder_precision, features = load_model(
        inputs, vlm, good, scratch, precision)

    out.mkdir(parents=True, exist_ok=True)
    runs = {"predictions.jsonl": features}
    if cfg.swap_test:  # the radar (or camera) input tensor replaced, then encoded as usual
        for kind in SUBSTITUTES:
            runs[f"predictions_{kind}.jsonl"] = encode(
                encoder, frames, f"decode: {kind} input", substitute=kind, seed=cfg.seed,
                precision=encoder_precision)
    norms = {}
    for name, feats in runs.items():
        tokens = project(captioner, feats, cfg.batch_size)
        if name == "predictions.jsonl":
            norms["token_norm_projector"] = float(tokens.float().norm(dim=-1).mean())
        texts = dict(zip(good, generate(captioner, tok, tokens, cfg, name, precision)))
        write_predictions(out / name, frame_ids, texts, {f: bad[f] for f in masked})
    emb = captioner.lm.get_input_embeddings().weight
    norms["token_norm_embedding"] = float(emb.detach().float().norm(dim=-1).mean())
    return {"format": fmt, "n_frames": len(frame_ids), "no_input_frames": len(masked), **norms,
            "files": sorted(runs), "splits": list(dict.fromkeys(cfg.splits))}


def write_predictions(path: Path, frame_ids: list[str], texts: Mapping[str, str],
                      no_input: Mapping[str, str] | None = None) -> None:
    """`{"frame_id", "text"}` lines (the predictions format score reads), written atomically;
    a frame in `no_input` gets `"text": ""` and `"no_input": <why its sensor data is missing>`."""
    from stages.common.jsonl import write_jsonl

    no_input = no_input or {}
    write_jsonl(path, ({"frame_id": fid, "text": "", "no_input": no_input[fid]}
                       if fid in no_input else {"frame_id": fid, "text": texts[fid]}
                       for fid in frame_ids))


def load_model(inputs: Inputs, vlm: VlmConfig, frame_ids: list[str],
               scratch: Path, precision: str = "float32"):
    """(captioner, tokenizer, encoder, input frames, the precision they are encoded in, encoder
    tokens) for the test frames.

    The captioner is the fine-tuned one (adapter checked complete); the encoder is the one in
    front of its projector (the frozen Stage 1 radar encoder, or the trained camera ResNet),
    kept so the swap test can run substituted inputs through it, in the same precision."""
    from safetensors.torch import load_file

    from stages.vlm.encoders import END_TO_END_RADAR
    from stages.vlm.sensors import (camera_records, device, encode_radar,
                                    radar_encoder_and_frames)
    from stages.nn.camera_encoder import CameraEncoder
    from stages.nn.projector import Projector
    from stages.training.checkpoint import load_align
    from stages.training.precision import attention
    from stages.vlm.captioner import RadarCaptioner
    from stages.vlm.features import encode
    from stages.vlm.loading import load_vlm, vlm_dirs
    from stages.vlm.lora import load_adapter

    ft = inputs["finetune"]
    ft_config = json.loads(ft.file("config.json").read_text())
    encoder_precision = encoding_precision(ft_config, precision)
    model, tok = load_vlm(*vlm_dirs(vlm, inputs), dtype=vlm.dtype, hidden_size=vlm.hidden_size,
                          attention=attention(precision, device()))
    # Folded into the base weights (W + s·B·A): the same function with one matmul per projection
    # instead of three plus a scale and an add, which the greedy loop's one-token steps are
    # bound by (decision 0234).
    lm = load_adapter(model, str(ft.file("adapter"))).merge_and_unload()
    align_dir = inputs["align"].path
    # a projector Stage 2 built fresh (camera, head tokens) has Stage 1's output norm
    norm = json.loads((align_dir / "config.json").read_text()).get(
        "projector", {}).get("output_norm", "layernorm")
    if ft_config["encoder"] == "radar":
        _, projector, _ = load_align(align_dir)
        encoder, frames = radar_encoder_and_frames(inputs, frame_ids)
        features = _load(encode_radar(inputs, frame_ids, scratch / "features-test.safetensors",
                                      encoder_precision))
    elif ft_config["encoder"] == "radar_detections":    # the frozen detect head's statements
        from stages.detection.rule import RULE_FILE, load_rule
        from stages.detection.tokens import detection_tokens

        rule_file = ft.file(RULE_FILE)      # head_tokens: written (decision 0236)
        saved_rule = load_rule(rule_file) if rule_file.is_file() else ()
        encoder, frames = detection_tokens(inputs["detect"], inputs["align"],
                                           inputs["project"].path, frame_ids,
                                           ft_config["n_tokens"], *saved_rule,
                                           digits=ft_config.get("detection_digits", False))
        projector = Projector(encoder.dim, vlm.hidden_size, norm)
        features = encode(encoder, frames, "decode: reading the detection head")
    elif ft_config["encoder"] in END_TO_END_RADAR:  # trained in Stage 2 (from scratch / tuned)
        from stages.training.checkpoint import build_align_modules
        from stages.training.data import RadarFrames, load_stats

        encoder, projector, _ = build_align_modules(
            json.loads((align_dir / "config.json").read_text()))
        encoder.load_state_dict(load_file(str(ft.file("encoder.safetensors"))))
        encoder.eval()
        project_art = inputs["project"]
        frames = RadarFrames(project_art.path, frame_ids,
                             load_stats(project_art.file("stats.json")))
        features = encode(encoder, frames, "decode: encoding radar", precision=encoder_precision)
    else:
        from stages.training.data import CameraFrames

        encoder = CameraEncoder()
        encoder.load_state_dict(load_file(str(ft.file("encoder.safetensors"))))
        encoder.eval()
        projector = Projector(encoder.dim, vlm.hidden_size, norm)
        frames = CameraFrames(camera_records(inputs["ingest"], frame_ids), ft_config["camera_size"])
        features = encode(encoder, frames, "decode: encoding camera", precision=encoder_precision)
    projector.load_state_dict(load_file(str(ft.file("projector.safetensors"))))
    captioner = RadarCaptioner(lm, projector, tok, ft_config["format"], features.shape[1])
    captioner.eval()
    return captioner.to(device()), tok, encoder.to(device()), frames, encoder_precision, features


def lm_precision(precision: str, trained_in: str | None, device=None) -> str:
    """The precision the LM decodes in: `auto` is the one `finetune` trained it in (recorded in
    its config.json), where this machine has bf16 units; an explicit float32 / bfloat16 is kept.
    An LM kept in fp32 for its encoder (decision 0240) was never judged decoding in bf16."""
    from stages.training.precision import resolve

    resolved = resolve(precision, device)
    return "float32" if precision == "auto" and trained_in == "float32" else resolved


def encoding_precision(ft_config: dict, precision: str) -> str:
    """The precision the sensor input is encoded in, real and substituted alike: the frozen
    Stage 1 encoder in `decode.precision`; the head's tokens in fp32, as `finetune` read them;
    an encoder trained in Stage 2 in the precision it was trained in (decision 0238)."""
    if ft_config["encoder"] == "radar":
        return precision
    if ft_config["encoder"] == "radar_detections":
        return "float32"
    return ft_config.get("encoder_precision", "float32")


def _load(path: Path):
    from safetensors.torch import load_file

    return load_file(str(path))["tokens"]


def project(captioner, features, batch_size: int):
    import torch

    dev = next(captioner.projector.parameters()).device
    with torch.no_grad():
        return torch.cat([captioner.projector(features[s:s + batch_size].to(dev))
                          for s in range(0, len(features), batch_size)])


def generate(captioner, tok, tokens, cfg: DecodeConfig, label: str,
             precision: str = "float32") -> list[str]:
    """Greedy captions in batches of `cfg.batch_size` (left-padded, KV cache), the LM in
    `precision` (resolved: `lm_precision`)."""
    from stages.training.precision import autocast

    texts = []
    starts = range(0, len(tokens), cfg.batch_size)
    for s in track(starts, f"decode: {label}", total=math.ceil(len(tokens) / cfg.batch_size)):
        with autocast(precision, tokens.device):
            ids = captioner.generate(tokens[s:s + cfg.batch_size], cfg.max_new_tokens)
        texts += [tok.decode(row, skip_special_tokens=True).strip() for row in ids]
    return texts

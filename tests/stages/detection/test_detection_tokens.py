"""Stage 2 on the detection head's set predictions (`finetune.encoder: radar_detections`,
stages/detection/tokens.py; decision 0233)."""
from __future__ import annotations

import json

import pytest
import torch

from artifacts.view import Artifact
from detect_fixture import build_detect_fixture
from schemas.captions import CaptionsConfig
from schemas.detect import DetectConfig
from stages.detection import extent
from stages.detection.head import CLASSES, Memory, predict, radar_set, radar_stats
from stages.detection.tokens import (AZIMUTH_NODES, DIGIT_DIM, RANGE_NODES, detection_tokens,
                                    digit_codes, gt_statements, statements, tent, token_dim)
from stages.kradar.elevation import MAPS

SMALL = dict(d_model=32, ffn=64, layers=2, n_queries=6, batch_size=8, eval_every=1, lr=2e-3,
             nproc=1)
K = len(CLASSES)


def test_statements_are_the_most_confident_queries_nearest_first():
    logits = torch.full((1, 5, K + 1), -4.0)
    no_object = torch.tensor([3.0, -3.0, 0.0, -2.0, 5.0])   # object-like: 1, 3, 2 (then 0, 4)
    logits[0, :, -1] = no_object
    logits[0, :, 0] = 0.0
    boxes = torch.zeros(1, 5, 8)
    boxes[0, :, 0] = torch.tensor([0.1, 0.5, 0.3, 0.2, 0.05])     # range / 80
    boxes[0, :, 1] = torch.tensor([0.0, -0.4, 0.2, 0.6, 0.0])     # azimuth / 53
    tok = statements(logits, boxes, 3)
    assert tok.shape == (1, 3, token_dim(K)) == (1, 3, K + 1 + 8 + RANGE_NODES + AZIMUTH_NODES)
    # queries 1, 2, 3 are kept (not 0 or 4, the least object-like), ordered by range: 3, 2, 1;
    # each token is scaled by its object probability (a non-object is a near-zero token)
    probs = logits.softmax(-1)[0]
    kept = [3, 2, 1]
    obj = 1 - probs[kept, -1]
    assert torch.allclose(tok[0, :, K + 1], torch.tensor([0.2, 0.3, 0.5]) * obj)
    assert torch.allclose(tok[0, :, K + 2], torch.tensor([0.6, 0.2, -0.4]) * obj)
    assert torch.allclose(tok[0, :, :K + 1], probs[kept] * obj[:, None])
    # the tent codes (each sums to 1 before the scaling): 0.2 * 80 = 16 m, on the 4 m node 4;
    # 0.6 * 53 = 31.8 deg, 0.95 of the way from node 7 (28 deg) to node 8 past the centre
    rng = tok[0, 0, K + 9:K + 9 + RANGE_NODES] / obj[0]
    az = tok[0, 0, K + 9 + RANGE_NODES:] / obj[0]
    assert rng[4] == pytest.approx(1.0) and float(rng.sum()) == pytest.approx(1.0)
    centre = AZIMUTH_NODES // 2
    assert az[centre + 7] == pytest.approx(0.05, abs=1e-5)
    assert az[centre + 8] == pytest.approx(0.95, abs=1e-5)
    # asking for more tokens than queries gives every query
    assert statements(logits, boxes, 9).shape[1] == 5


def test_tent_codes_interpolate_and_clamp():
    codes = tent(torch.tensor([2.25, -1.0, 100.0]), 5)
    assert codes.tolist() == [[0, 0, 0.75, 0.25, 0], [1, 0, 0, 0, 0], [0, 0, 0, 0, 1]]
    # the code is linear in the position: its weighted node index gives the position back
    pos = torch.linspace(0, 4, 17)
    assert torch.allclose((tent(pos, 5) * torch.arange(5.0)).sum(-1), pos)


def test_digit_codes_spell_the_number_the_caption_writes():
    """Decision 0241: a minus flag, then one-hot hundreds, tens and units of the value rounded
    half away from zero, as `render.half_up` writes it."""
    from stages.captioning.render import half_up

    values = [53.4, -7.5, 0.4, -0.4, 80.0, 9.5, -52.51, 2.5]
    codes = digit_codes(torch.tensor(values))
    assert codes.shape == (len(values), DIGIT_DIM) == (len(values), 31)
    for value, code in zip(values, codes):
        written = half_up(value)
        places = code[1:].reshape(3, 10)
        assert torch.all(places.sum(-1) == 1)                       # one digit per place
        spelled = int("".join(str(int(d)) for d in places.argmax(-1)))
        assert (-spelled if code[0] else spelled) == written, value
    # the tokens carry them after the tent codes, scaled like the rest of the statement
    logits = torch.zeros(1, 2, K + 1)
    boxes = torch.zeros(1, 2, 8)
    boxes[0, :, 0] = torch.tensor([0.5, 0.25])            # 40 m, 20 m
    boxes[0, :, 1] = torch.tensor([-13 / 53, 31 / 53])    # -13 deg, 31 deg
    tok = statements(logits, boxes, 2, digits=True)
    assert tok.shape == (1, 2, token_dim(K, digits=True)) == (1, 2, token_dim(K) + 2 * DIGIT_DIM)
    scale = 1 - logits.softmax(-1)[0, 0, -1]
    first = tok[0, 0, token_dim(K):] / scale                 # nearest first: the 20 m one
    assert torch.allclose(first, torch.cat([digit_codes(torch.tensor(20.0)),
                                            digit_codes(torch.tensor(31.0))]))
    assert torch.equal(statements(logits, boxes, 2)[..., :token_dim(K)], tok[..., :token_dim(K)])


def test_gt_statements_state_the_fov_objects_as_the_head_states_its_own():
    """Decision 0242: nearest first, one-hot classes, the exact box, zeros after; objects outside
    the FOV left out; the same layout (and width) as the head's written statements."""
    from schemas.finetune import FinetuneConfig
    from stages.detection.head import encode_target

    def obj(cls, x, y):
        import math
        return {"class": cls, "x": x, "y": y, "l": 4.5, "w": 1.8, "heading_deg": 10.0,
                "range_m": math.hypot(x, y), "azimuth_deg": math.degrees(math.atan2(y, x))}

    far, near, outside = obj("Sedan", 40.0, 5.0), obj("Bus or Truck", 12.0, -3.0), obj("Sedan", 5.0, 30.0)
    frames = [{"objects": [far, outside, near]}, {"objects": []}]
    tok = gt_statements(frames, (80.0, 53.0), 4, digits=True)
    assert tok.shape == (2, 4, token_dim(K, digits=True))
    assert torch.all(tok[1] == 0) and torch.all(tok[0, 2:] == 0)        # empty slots are zero
    for q, o in enumerate((near, far)):                                  # nearest first
        target = encode_target(o)
        assert int(tok[0, q, :K].argmax()) == int(target[0])
        assert tok[0, q, :K + 1].sum() == pytest.approx(1.0) and tok[0, q, K] < 1e-6
        assert torch.allclose(tok[0, q, K + 1:K + 9], torch.tensor(target[1:]), atol=1e-6)
        assert torch.equal(tok[0, q, -2 * DIGIT_DIM:-DIGIT_DIM], digit_codes(torch.tensor(o["range_m"])))
    with pytest.raises(ValueError, match="finetune.gt_statements=0.5.*finetune.encoder='radar'"):
        FinetuneConfig(encoder="radar", gt_statements=0.5)


def _trained_head(arts, root):
    from stages import detect

    out, scratch = root / "det-out", root / "det-scratch"
    out.mkdir()
    scratch.mkdir()
    trained = detect.run(DetectConfig(epochs=2, **SMALL), arts, out, scratch,
                         captions=CaptionsConfig())
    return Artifact("detect", "d" * 64, out, {"outputs": trained})


def test_tokens_state_the_heads_detections(detect_small, tmp_path):
    head = _trained_head(detect_small, tmp_path)
    ids = [f"3/{i:05d}" for i in range(12)]
    module, frames = detection_tokens(head, detect_small["align"],
                                      detect_small["project"].path, ids, 4)
    with torch.no_grad():
        tok = module(torch.stack([frames[i] for i in range(len(ids))]))
    assert tok.shape == (12, 4, module.dim)
    # each token is one of the detections detect_predict writes, in metres and degrees
    memory = Memory(radar_set(detect_small["project"].path, ids,
                              radar_stats(detect_small["align"].path)),
                    module.encoder, module.features, 8, True, "val", module.local)
    dets = predict(module.head, memory, 8)
    for frame_tok, frame_dets in zip(tok, dets):
        obj = frame_tok[:, K + 9:K + 9 + RANGE_NODES].sum(-1)   # a tent code sums to 1
        frame_tok = frame_tok / obj[:, None]
        ranges = frame_tok[:, K + 1] * 80.0
        assert (ranges[1:] >= ranges[:-1]).all()                     # nearest first
        for r, a in zip(ranges.tolist(), (frame_tok[:, K + 2] * 53.0).tolist()):
            assert min(abs(r - d["range_m"]) + abs(a - d["azimuth_deg"])
                       for d in frame_dets) < 0.01
    # the swap test's zero input gives other statements
    with torch.no_grad():
        zeros = module(torch.zeros(2, *frames[0].shape))
    assert not torch.allclose(zeros, tok[:2])


def captions_for(ingest: Artifact, root) -> Artifact:
    """A `captions` artifact of the ingest frames' JSON captions (as `captions` builds them)."""
    from stages.captioning import render

    root.mkdir(parents=True)
    rows = []
    for line in (ingest.path / "frames.jsonl").read_text().splitlines():
        rec = json.loads(line)
        count, objs = render.select(rec["objects"], top_k=4)
        rows.append(json.dumps({"frame_id": rec["frame_id"], "seq": rec["seq"],
                                "split": rec["split"], "weather": rec["weather"],
                                "json": render.json_caption(count, objs),
                                "n_objects": count}) + "\n")
    (root / "captions.jsonl").write_text("".join(rows))
    return Artifact("captions", "c" * 64, root, {"outputs": {"format": "json",
                                                             "n_frames": len(rows)}})


@pytest.mark.parametrize("digits, gt_share", [(False, 0.0), (True, 0.5)])
def test_finetune_and_decode_read_the_head(detect_small, tmp_path, digits, gt_share):
    """encoder: radar_detections end to end: a fresh projector over the head's statements,
    trained in finetune; decode reads the head itself (and swaps its radar input), with the
    statements' digit codes when finetune had them (its projector's width says so)."""
    from schemas.decode import DecodeConfig
    from schemas.finetune import FinetuneConfig
    from schemas.lm_prior import LmPriorConfig
    from schemas.vlm import VlmConfig
    from stages import decode, finetune, lm_prior

    vlm = VlmConfig(hidden_size=64)
    cap = captions_for(detect_small["ingest"], tmp_path / "captions")
    lm_out = lm_prior.run(LmPriorConfig(steps=10, vocab_size=384, layers=2, batch_size=16,
                                        vision=False),
                          {"captions": cap}, tmp_path / "lm", tmp_path / "lm-scratch", vlm=vlm,
                          captions=CaptionsConfig())
    arts = {**detect_small, "captions": cap,
            "lm_prior": Artifact("lm_prior", "l" * 64, tmp_path / "lm", {"outputs": lm_out}),
            "detect": _trained_head(detect_small, tmp_path)}
    cfg = FinetuneConfig(encoder="radar_detections", detection_tokens=5, epochs=1,
                         batch_size=8, lora_r=4, lora_modules="all", detection_digits=digits,
                         gt_statements=gt_share)
    out = finetune.run(cfg, arts, tmp_path / "ft", tmp_path / "ft-scratch", vlm=vlm)
    assert out["encoder"] == "radar_detections" and out["n_tokens"] == 5
    width = token_dim(K, digits)
    # the GT statements were built for the train frames, and drawn from the seed alone
    assert (tmp_path / "ft-scratch" / "gt_statements.safetensors").is_file() == (gt_share > 0)
    if gt_share:
        job = {"gt_features": str(tmp_path / "ft-scratch" / "gt_statements.safetensors")}
        tokens, draws = finetune.gt_statement_draws(job, cfg, 400)
        again = finetune.gt_statement_draws(job, cfg, 400)[1]
        assert tokens.shape[1:] == (5, width) and torch.equal(draws, again)
        assert 0.4 < draws.float().mean() < 0.6
    assert out["trainable_params"]["projector"] == (width * 64 + 64) + (64 * 64 + 64) + 128
    arts["finetune"] = Artifact("finetune", "f" * 64, tmp_path / "ft", {"outputs": out})
    dec = decode.run(DecodeConfig(max_new_tokens=8, batch_size=8), arts, tmp_path / "dec",
                     tmp_path / "dec-scratch", vlm=vlm)
    assert dec["n_frames"] == 36 and len(dec["files"]) == 3
    rows = [json.loads(x) for x in (tmp_path / "dec" / "predictions.jsonl").read_text().split("\n")
            if x]
    assert len(rows) == 36 and all(isinstance(r["text"], str) for r in rows)


def test_the_stages_read_detect_only_for_radar_detections():
    from pipeline.registry import DEFAULT_TABLE
    from schemas.config import PipelineConfig

    plain = PipelineConfig(finetune={"encoder": "radar"})
    reads = PipelineConfig()                        # the demo default reads the head
    for stage in ("finetune", "decode"):
        spec = DEFAULT_TABLE.spec(stage)
        assert "detect" not in spec.inputs(plain)
        assert "detect" in spec.inputs(reads)
    assert reads.finetune.encoder == "radar_detections"
    with pytest.raises(ValueError, match="set detect.enabled=true"):
        PipelineConfig(detect={"enabled": False})
    # unset epochs / LoRA placement: the encoder's own; a set value wins
    assert (reads.finetune.epochs, reads.finetune.lora_modules) == (12, "all")
    assert (plain.finetune.epochs, plain.finetune.lora_modules) == (4, "qk")
    assert PipelineConfig(finetune={"epochs": 3, "lora_modules": "qk"}).finetune.epochs == 3
    # the head's captioner weighs class words up (decision 0237); the paper's Stage 2 does not
    assert (reads.finetune.class_weight, plain.finetune.class_weight) == (3.0, 1.0)


def test_turning_the_head_off_under_it_names_both_keys():
    from pipeline.config import load_config
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        load_config(None, ["detect.enabled=false"])
    assert str(e.value).endswith("demo.yaml: finetune.encoder=radar_detections reads the detect "
                                 "stage's head, which detect.enabled=false turns off: set "
                                 "detect.enabled=true (or another finetune.encoder)")
    assert load_config(None, ["detect.enabled=false", "finetune.encoder=radar"]).config


def test_written_statements_are_the_written_queries_first_and_nothing_else():
    """Decision 0236: with `written`, the tokens are the queries the rule writes, nearest
    first and unscaled, then zeros; a relabelled query states its written class."""
    logits = torch.full((1, 5, K + 1), -4.0)
    logits[0, :, 0] = 2.0                                   # every query: most likely a Sedan
    logits[0, 4, -1] = 6.0                                  # query 4: most likely no object
    boxes = torch.zeros(1, 5, 8)
    boxes[0, :, 0] = torch.tensor([0.1, 0.5, 0.3, 0.2, 0.05])
    written = torch.tensor([[-1, 0, -1, 1, -1]])            # 1 as Sedan, 3 relabelled a truck
    tok = statements(logits, boxes, 4, written)
    probs = logits.softmax(-1)[0]
    assert torch.allclose(tok[0, :2, K + 1], torch.tensor([0.2, 0.5]))   # 3 then 1, unscaled
    assert tok[0, 2:].abs().sum() == 0                                   # nothing else
    assert int(tok[0, 0, :K].argmax()) == 1 and int(tok[0, 1, :K].argmax()) == 0
    assert tok[0, 0, 1] == pytest.approx(float(probs[3, 0]))             # the two swapped
    assert tok[0, 0, 0] == pytest.approx(float(probs[3, 1]))
    assert torch.allclose(tok[0, 1, :K + 1], probs[1])
    assert tok[0, 0, K] == pytest.approx(float(probs[3, K]))             # no-object kept
    # nothing written: every token is zero
    assert statements(logits, boxes, 4, torch.full((1, 5), -1)).abs().sum() == 0
    # `rest`: the written ones as before, flagged, then the most object-like others, scaled
    both = statements(logits, boxes, 4, written, rest=True)
    assert both.shape == (1, 4, token_dim(K) + 1)
    assert torch.equal(both[0, :2, :-1], tok[0, :2]) and both[0, :, -1].tolist() == [1, 1, 0, 0]
    obj = 1 - probs[:, K]
    assert torch.allclose(both[0, 2:, K + 1], torch.tensor([0.1, 0.3]) * obj[[0, 2]])


@pytest.mark.parametrize("elevation", [False, True])
def test_written_tokens_state_what_detect_predict_writes(tmp_path, elevation):
    """The tokens of `head_tokens: written` hold, nearest first, exactly the objects of the
    head's caption (`detect_predict`'s predictions.jsonl), from the rule chosen on val by the
    same code; decode's rule file gives the same tokens. With elevation maps in `project`, the
    truck classifier reads them in `detect`, `detect_predict` and the token pass alike."""
    from schemas.detect_predict import DetectPredictConfig
    from stages import detect_predict
    from stages.detection.rule import RULE_FILE, choose_on_val, load_rule, save_rule
    from stages.captioning import parse
    from stages.captioning.vocab import class_word

    detect_small = build_detect_fixture(tmp_path / "store", elevation=elevation)
    arts = {**detect_small, "detect": _trained_head(detect_small, tmp_path)}
    trucks = json.loads((arts["detect"].path / "config.json").read_text())["truck_classifier"]
    assert trucks["elevation"] is elevation
    assert len(trucks["weights"]) == extent.N_FEATURES + (2 * len(MAPS) if elevation else 0)
    cfg, caps = DetectPredictConfig(min_box_score=0.0), CaptionsConfig()
    pout = tmp_path / "pred"
    pout.mkdir()
    predicted = detect_predict.run(cfg, arts, pout, tmp_path / "pred-scratch", captions=caps)
    rule, val = choose_on_val(arts, cfg, caps)
    assert rule.threshold == predicted["score_threshold"]
    assert rule.truck_logit == predicted["truck_logit_threshold"]
    assert val["f1"] == predicted["metrics"]["val_f1"]
    save_rule(tmp_path / RULE_FILE, rule, (80.0, 53.0), val)
    assert load_rule(tmp_path / RULE_FILE) == (rule, (80.0, 53.0), False)

    texts = {r["frame_id"]: r["text"] for r in map(json.loads,
                                                   (pout / "predictions.jsonl").open())}
    ids = list(texts)
    module, frames = detection_tokens(arts["detect"], arts["align"], arts["project"].path,
                                      ids, 6, rule, (caps.max_range_m, caps.max_abs_azimuth_deg))
    assert frames[0].shape[0] == 5 + (len(MAPS) if elevation else 0)
    with torch.no_grad():
        tok = module(torch.stack([frames[i] for i in range(len(ids))]))
    n_objects = 0
    for fid, frame_tok in zip(ids, tok):
        caption = parse.parse(texts[fid], "json", caps.top_k)
        stated = frame_tok[frame_tok.abs().sum(-1) > 0]
        assert len(stated) == min(caption.count, 6)
        for o, t in zip(caption.objects, stated):       # the caption's top-k, in its order
            assert abs(float(t[K + 1]) * 80.0 - o.range_m) <= 0.501
            assert abs(float(t[K + 2]) * 53.0 - o.azimuth_deg) <= 0.501
            assert class_word(CLASSES[int(t[:K].argmax())]) == o.cls
        n_objects += len(caption.objects)
    assert n_objects > 0

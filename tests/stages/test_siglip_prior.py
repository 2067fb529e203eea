"""The `siglip_prior` stage (demo stand-in for a pretrained SigLIP) and the teacher loading it."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import zarr
from PIL import Image

from artifacts.view import Artifact
from schemas.siglip_prior import SiglipPriorConfig, SiglipPriorOutputs
from schemas.teacher import TeacherConfig
from stages import siglip_prior, teacher

SEQS = {"1": "train", "2": "train", "3": "train", "4": "val", "5": "test"}
SMALL = {"steps": 80, "batch_size": 8, "lr": 3e-3,
         "vision": {"image_size": 16, "patch_size": 8, "hidden_size": 16, "intermediate_size": 32,
                    "num_hidden_layers": 1, "num_attention_heads": 2},
         "text": {"hidden_size": 16, "intermediate_size": 32, "num_hidden_layers": 1,
                  "num_attention_heads": 2, "max_length": 12}}


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("PIPELINE_PROGRESS", "0")
    torch.set_num_threads(1)


@pytest.fixture
def inputs(tmp_path):
    """Stereo PNGs whose left half shows a bright block in the quadrant the caption names."""
    rng = np.random.default_rng(0)
    (tmp_path / "cam").mkdir()
    texts = ["There is 1 object: a sedan far to the left.", "There is 1 object: a sedan to the right.",
             "There is 1 object: a bus near, left.", "There is 1 object: a bus near, right.",
             "There are no objects."]
    frames, captions = [], []
    for seq, split in SEQS.items():
        for i in range(8):
            q = int(rng.integers(len(texts)))
            img = (rng.random((16, 32, 3)) * 60).astype(np.uint8)
            if q < 4:
                r, c = divmod(q, 2)
                img[8 * r:8 * r + 8, 8 * c:8 * c + 8] = 255  # right eye (x >= 16) never shown
            png = tmp_path / "cam" / f"{seq}_{i}.png"
            Image.fromarray(img).save(png)
            fid = f"{seq}/{i:05d}"
            frames.append({"frame_id": fid, "seq": int(seq), "split": split,
                           "files": {"camera": str(png)}, "objects": []})
            captions.append({"frame_id": fid, "seq": int(seq), "split": split, "prose": texts[q],
                             "json": "{}"})
    for name, recs in (("ingest", frames), ("captions", captions)):
        (tmp_path / name).mkdir()
        (tmp_path / name / f"{'frames' if name == 'ingest' else 'captions'}.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in recs))
    return {"ingest": Artifact("ingest", "i" * 64, tmp_path / "ingest", {}),
            "captions": Artifact("captions", "c" * 64, tmp_path / "captions",
                                 {"outputs": {"format": "json"}})}


def _run(inputs, root, **over):
    out = root / "out"
    out.mkdir(parents=True)
    outputs = siglip_prior.run(SiglipPriorConfig(**{**SMALL, **over}), inputs, out, root / "s")
    return out, SiglipPriorOutputs.model_validate(outputs)


def test_training_lowers_the_sigmoid_loss_and_saves_a_vision_tower(inputs, tmp_path):
    from transformers import SiglipVisionModel

    out, outputs = _run(inputs, tmp_path / "a")
    m = outputs.metrics
    assert outputs.n_pairs == 24                       # train split only
    assert m["loss_final"] < 0.75 * m["loss_first"], m
    assert m["val_loss_final"] < 0.95 * m["val_loss_first"], m  # an unseen sequence
    vocab = json.loads((out / "vocab.json").read_text())
    assert vocab["tokens"][:2] == ["<pad>", "<unk>"] and "sedan" in vocab["tokens"]
    assert outputs.vocab_size == len(vocab["tokens"]) and vocab["max_length"] == 12

    model = SiglipVisionModel.from_pretrained(str(out / "vision"), local_files_only=True)
    assert (out / "vision" / "model.safetensors").exists()
    assert (model.config.image_size, model.config.hidden_size) == (16, 16)
    assert not list(out.rglob("*.bin")) and not list(out.rglob("*.pkl"))


def test_run_is_deterministic(inputs, tmp_path):
    from safetensors.torch import load_file

    a, out_a = _run(inputs, tmp_path / "a", steps=5)
    b, out_b = _run(inputs, tmp_path / "b", steps=5)
    assert out_a.metrics["loss_final"] == out_b.metrics["loss_final"]
    wa, wb = (load_file(str(p / "vision" / "model.safetensors")) for p in (a, b))
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_vocabulary_encoding_and_distinct_caption_batches():
    vocab = siglip_prior.build_vocab(["There are no objects.", "A sedan at 9 m."])
    assert vocab == ["<pad>", "<unk>", ".", "9", "a", "are", "at", "m", "no", "objects",
                     "sedan", "there"]
    index = {w: i for i, w in enumerate(vocab)}
    assert siglip_prior.encode("a bus at 9 m.", index, 8) == [4, 1, 6, 3, 7, 2, 0, 0]
    assert len(siglip_prior.encode("a " * 20, index, 8)) == 8
    texts = ["x", "x", "x", "y", "z", "y"]
    batch = siglip_prior.distinct_batches(texts, 8, torch.Generator().manual_seed(0))
    assert sorted(texts[i] for i in batch) == ["x", "y", "z"]


def test_mismatched_tower_sizes_are_a_clear_error(inputs, tmp_path):
    with pytest.raises(ValueError, match="text.hidden_size .* must equal"):
        _run(inputs, tmp_path, text={**SMALL["text"], "hidden_size": 24})


def test_teacher_loads_the_trained_tower(inputs, tmp_path):
    from transformers import SiglipVisionModel

    out, _ = _run(inputs, tmp_path / "prior", steps=3)
    prior = Artifact("siglip_prior", "s" * 64, out, {})
    cfg = TeacherConfig(grid=(1, 1), splits=["val"])
    with_prior = {"ingest": inputs["ingest"], "siglip_prior": prior}
    fp = teacher.partitions(cfg, with_prior)
    assert fp != teacher.partitions(cfg, {"ingest": inputs["ingest"]})  # the tower is in the key
    part = tmp_path / "teacher"
    part.mkdir()
    summary = teacher.run_partition(cfg, with_prior, "4", part, tmp_path / "scratch")
    assert summary["dim"] == 16                        # the prior's size, not teacher.demo's
    group = zarr.open_group(str(part / "teacher.zarr"), mode="r")
    assert group["tokens"].attrs["teacher"] == "siglip_prior"

    model = SiglipVisionModel.from_pretrained(str(out / "vision")).eval()
    cam = json.loads((inputs["ingest"].path / "frames.jsonl").read_text()
                     .splitlines()[24])["files"]["camera"]   # first val frame
    with torch.no_grad():
        ref = model(pixel_values=torch.from_numpy(teacher.preprocess(cam, 16))[None])
    np.testing.assert_allclose(group["tokens"][0, 0], ref.last_hidden_state[0].mean(0).numpy(),
                               rtol=1e-5, atol=1e-5)


def test_registry_enables_the_prior_only_without_a_model_path():
    from pipeline.registry import DEFAULT_TABLE
    from schemas.config import PipelineConfig

    spec = DEFAULT_TABLE.spec
    on = PipelineConfig(siglip_prior={"enabled": True})
    assert spec("siglip_prior").enabled(on)
    assert spec("teacher").inputs(on) == ("ingest", "siglip_prior")
    names = DEFAULT_TABLE.names
    assert names.index("siglip_prior") < names.index("teacher")
    paper = PipelineConfig(siglip_prior={"enabled": True}, teacher={"model_path": "/models/siglip"})
    assert not spec("siglip_prior").enabled(paper) and spec("teacher").inputs(paper) == ("ingest",)
    default = PipelineConfig()  # off by default (decision 0066)
    assert not spec("siglip_prior").enabled(default)
    assert spec("teacher").inputs(default) == ("ingest",)

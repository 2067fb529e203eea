"""The `siglip_prior` stage (demo stand-in for a pretrained SigLIP), its random-scene corpus and
the teacher loading the tower it trains."""
from __future__ import annotations

import functools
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
from stages.vlm import siglip
from stages.kradar.camera_corpus import render_corpus

SMALL = {"corpus_size": 96, "holdout": 24, "epochs": 6, "batch_size": 16, "lr": 3e-3,
         "workers": 1, "invariance": 0.1,
         "vision": {"image_size": 32, "patch_size": 8, "hidden_size": 32, "intermediate_size": 64,
                    "num_hidden_layers": 1, "num_attention_heads": 2}}


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("PIPELINE_PROGRESS", "0")
    torch.set_num_threads(1)


@pytest.fixture
def inputs(tmp_path):
    """An ingest artifact (test geometry) with a few val frames and their stereo PNGs."""
    rng = np.random.default_rng(0)
    (tmp_path / "cam").mkdir()
    frames = []
    for i in range(6):
        png = tmp_path / "cam" / f"{i}.png"
        Image.fromarray((rng.random((18, 64, 3)) * 255).astype(np.uint8)).save(png)
        objects = [{"class": "Sedan", "range_m": 10.0 + 5 * k, "azimuth_deg": 0.0}
                   for k in range(i % 3)]
        frames.append({"frame_id": f"4/{i:05d}", "seq": 4, "split": "val",
                       "files": {"camera": str(png)}, "objects": objects})
    (tmp_path / "ingest").mkdir()
    (tmp_path / "ingest" / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in frames))
    return {"ingest": Artifact("ingest", "i" * 64, tmp_path / "ingest",
                               {"outputs": {"geometry": "test"}})}


def _run(inputs, root, **over):
    out = root / "out"
    out.mkdir(parents=True)
    outputs = siglip_prior.run(SiglipPriorConfig(**{**SMALL, **over}), inputs, out, root / "s")
    return out, SiglipPriorOutputs.model_validate(outputs)


def test_corpus_is_seeded_varied_and_independent_of_workers():
    transform = functools.partial(siglip.pixel_values, image_size=16)
    a, scenes_a = render_corpus("test", 300, transform, seed=3, workers=1)
    b, scenes_b = render_corpus("test", 300, transform, seed=3, workers=2)
    assert a.shape == (300, 1, 3, 16, 16) and a.dtype == np.float16
    assert np.array_equal(a, b) and scenes_a == scenes_b        # chunks carry their own seeds
    assert -1.0 <= float(a.min()) and float(a.max()) <= 1.0
    c, _ = render_corpus("test", 300, transform, seed=4)
    assert not np.array_equal(a, c)
    counts = [len(s) for s in scenes_a]
    assert min(counts) == 0 and max(counts) >= 6               # empty roads to busy ones
    classes = {o["class"] for s in scenes_a for o in s}
    assert {"Sedan", "Pedestrian"} <= classes
    with pytest.raises(ValueError, match="unknown geometry"):
        render_corpus("huge", 4, transform, seed=0)


def test_second_views_show_the_same_objects_in_another_look():
    transform = functools.partial(siglip.pixel_values, image_size=16)
    two, scenes = render_corpus("test", 40, transform, seed=1, views=2)
    assert two.shape == (40, 2, 3, 16, 16)
    # another road, light or weather: the views differ, by far more than sensor noise
    diff = np.abs(two[:, 0].astype(np.float32) - two[:, 1].astype(np.float32)).mean((1, 2, 3))
    assert np.median(diff) > 0.05
    assert any(scenes)   # one object list per scene, shared by its views


def test_scene_targets_count_what_a_caption_says():
    cfg = SiglipPriorConfig()
    objects = [{"class": "Sedan", "range_m": 10.0, "azimuth_deg": 0.0},         # ahead, band 0
               {"class": "Sedan", "range_m": 45.0, "azimuth_deg": 50.0},        # far left, band 2
               {"class": "Bus or Truck", "range_m": 79.0, "azimuth_deg": -30.0},  # right, band 3
               {"class": "Pedestrian", "range_m": 90.0, "azimuth_deg": 0.0},    # beyond 80 m
               {"class": "Pedestrian", "range_m": 5.0, "azimuth_deg": 60.0}]    # outside ±53°
    t = dict(zip(siglip_prior.target_names(cfg), siglip_prior.scene_targets(objects, cfg)))
    assert t["count"] == 3 and t["class:sedan"] == 2 and t["class:truck"] == 1
    assert t["class:pedestrian"] == 0
    assert (t["sector:ahead"], t["sector:far left"], t["sector:right"]) == (1, 1, 1)
    assert [t[k] for k in t if k.startswith("range:")] == [1, 0, 1, 1]
    assert len(t) == len(siglip_prior.scene_targets([], cfg)) == 1 + 7 + 7 + 4


def test_pretraining_learns_scene_content_and_saves_a_vision_tower(inputs, tmp_path):
    from transformers import SiglipVisionModel

    out, outputs = _run(inputs, tmp_path / "a")
    m = outputs.metrics
    assert outputs.n_scenes == 96 and outputs.n_targets == 19 and outputs.views == 2
    assert m["loss_final"] < 0.8 * m["loss_first"], m
    assert m["val_loss_final"] < m["val_loss_first"], m              # held-out scenes
    assert {"dataset_val_count_rmse", "dataset_val_count_rmse_mean_baseline"} <= m.keys()
    names = json.loads((out / "targets.json").read_text())["names"]
    assert names[0] == "count" and "class:truck" in names

    model = SiglipVisionModel.from_pretrained(str(out / "vision"), local_files_only=True)
    assert (out / "vision" / "model.safetensors").exists()
    assert (model.config.image_size, model.config.hidden_size) == (32, 32)
    assert not list(out.rglob("*.bin")) and not list(out.rglob("*.pkl"))


def test_run_is_deterministic(inputs, tmp_path):
    from safetensors.torch import load_file

    a, out_a = _run(inputs, tmp_path / "a", epochs=1)
    b, out_b = _run(inputs, tmp_path / "b", epochs=1)
    assert out_a.metrics["loss_final"] == out_b.metrics["loss_final"]
    wa, wb = (load_file(str(p / "vision" / "model.safetensors")) for p in (a, b))
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_the_invariance_term_pulls_two_looks_of_a_scene_together(inputs, tmp_path):
    """Trained with the two-view term, a tower moves its tokens less between two looks of one
    scene than the same tower trained without it (0: one view, no term)."""
    from transformers import SiglipVisionModel

    transform = functools.partial(siglip.pixel_values, image_size=32)
    pairs, _ = render_corpus("test", 32, transform, seed=99, views=2)
    x = torch.from_numpy(pairs.astype(np.float32))
    spread = {}
    for weight in (0.0, 1.0):
        out, outputs = _run(inputs, tmp_path / str(weight), invariance=weight)
        assert outputs.views == (2 if weight else 1)
        model = SiglipVisionModel.from_pretrained(str(out / "vision")).eval()
        with torch.no_grad():
            a, b = (model(pixel_values=x[:, v]).last_hidden_state for v in (0, 1))
        spread[weight] = float(((a - b) ** 2).mean() / (a.var(0).mean() + 1e-12))
    assert spread[1.0] < spread[0.0], spread


def test_a_holdout_as_large_as_the_corpus_is_a_clear_error(inputs, tmp_path):
    with pytest.raises(ValueError, match=r"holdout[\s\S]*must be smaller"):  # at load
        _run(inputs, tmp_path, holdout=96)


def test_teacher_loads_the_trained_tower(inputs, tmp_path):
    from transformers import SiglipVisionModel

    out, _ = _run(inputs, tmp_path / "prior", epochs=1)
    prior = Artifact("siglip_prior", "s" * 64, out, {})
    cfg = TeacherConfig(grid=(1, 1), splits=["val"])
    with_prior = {"ingest": inputs["ingest"], "siglip_prior": prior}
    fp = teacher.partitions(cfg, with_prior)
    assert fp != teacher.partitions(cfg, {"ingest": inputs["ingest"]})  # the tower is in the key
    part = tmp_path / "teacher"
    part.mkdir()
    summary = teacher.run_partition(cfg, with_prior, "4", part, tmp_path / "scratch")
    assert summary["dim"] == 32                        # the prior's size, not teacher.demo's
    group = zarr.open_group(str(part / "teacher.zarr"), mode="r")
    assert group["tokens"].attrs["teacher"] == "siglip_prior"

    model = SiglipVisionModel.from_pretrained(str(out / "vision")).eval()
    cam = json.loads((inputs["ingest"].path / "frames.jsonl").read_text()
                     .splitlines()[0])["files"]["camera"]
    with torch.no_grad():
        ref = model(pixel_values=torch.from_numpy(siglip.preprocess(cam, 32))[None])
    np.testing.assert_allclose(group["tokens"][0, 0], ref.last_hidden_state[0].mean(0).numpy(),
                               rtol=1e-5, atol=1e-5)


def test_registry_enables_the_prior_only_without_a_model_path():
    from pipeline.registry import DEFAULT_TABLE
    from schemas.config import PipelineConfig

    spec = DEFAULT_TABLE.spec
    default = PipelineConfig()                         # on by default (decision 0067)
    assert spec("siglip_prior").enabled(default)
    assert spec("siglip_prior").inputs(default) == ("ingest",)
    assert spec("teacher").inputs(default) == ("ingest", "siglip_prior")
    names = DEFAULT_TABLE.names
    assert names.index("siglip_prior") < names.index("teacher")
    paper = PipelineConfig(teacher={"model_path": "/models/siglip"})
    assert not spec("siglip_prior").enabled(paper) and spec("teacher").inputs(paper) == ("ingest",)
    off = PipelineConfig(siglip_prior={"enabled": False})
    assert not spec("siglip_prior").enabled(off) and spec("teacher").inputs(off) == ("ingest",)

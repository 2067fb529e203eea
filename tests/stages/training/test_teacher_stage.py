"""The `teacher` stage: local-directory loading, SigLIP preprocessing, pooling, partitions."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
import zarr
from PIL import Image

from artifacts.view import Artifact
from schemas.teacher import TeacherConfig, TeacherOutputs
from stages import teacher
from stages.vlm import siglip

SEQS = {"1": "train", "2": "val", "3": "test"}


def _stereo_png(path, rng, size=(48, 40)):
    w, h = size
    img = (rng.random((h, 2 * w, 3)) * 255).astype(np.uint8)
    img[:, w:] = 255  # right eye white: using it would change every token
    Image.fromarray(img).save(path)


@pytest.fixture
def ingest(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "cam").mkdir()
    (tmp_path / "ingest").mkdir()
    recs = []
    for seq, split in SEQS.items():
        for i in range(3):
            png = tmp_path / "cam" / f"{seq}_{i}.png"
            _stereo_png(png, rng)
            recs.append({"frame_id": f"{seq}/{i:05d}", "seq": int(seq), "split": split,
                         "files": {"camera": str(png)}, "objects": []})
    (tmp_path / "ingest" / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return Artifact("ingest", "i" * 64, tmp_path / "ingest", {})


@pytest.fixture
def siglip_dir(tmp_path):
    from transformers import SiglipVisionConfig, SiglipVisionModel

    torch.manual_seed(1)
    config = SiglipVisionConfig(image_size=32, patch_size=8, hidden_size=24, intermediate_size=48,
                                num_hidden_layers=1, num_attention_heads=2)
    path = tmp_path / "siglip"
    SiglipVisionModel(config).save_pretrained(str(path))
    return path


def _run(cfg, ingest, root):
    inputs = {"ingest": ingest}
    parts = {}
    for name in teacher.partitions(cfg, inputs):
        out = root / name
        out.mkdir(parents=True)
        parts[name] = (out, teacher.run_partition(cfg, inputs, name, out, root / "scratch"))
    return parts, teacher.finalize(cfg, inputs, parts, root)


def test_local_siglip_directory_tokens_are_pooled_patches(ingest, siglip_dir, tmp_path):
    from transformers import SiglipVisionModel

    cfg = TeacherConfig(model_path=str(siglip_dir), grid=(2, 2), batch_size=2)
    parts, outputs = _run(cfg, ingest, tmp_path / "teacher")
    assert sorted(parts) == ["1", "2"]                 # test split excluded by default
    assert TeacherOutputs.model_validate(outputs).dim == 24
    assert outputs == {"dim": 24, "n_tokens": 4, "grid": [2, 2], "n_frames": 6, "bad_frames": []}

    group = zarr.open_group(str(parts["1"][0] / "teacher.zarr"), mode="r")
    tokens = group["tokens"][:]
    assert tokens.shape == (3, 4, 24) and tokens.dtype == np.float32
    assert [str(x) for x in group["frame_id"][:]] == ["1/00000", "1/00001", "1/00002"]
    assert group["tokens"].metadata.dimension_names == ("frame", "token", "dim")

    # Reference: the saved model, the left half, and a manual 2×2 mean of the 4×4 patch grid.
    model = SiglipVisionModel.from_pretrained(str(siglip_dir)).eval()
    cam = json.loads((ingest.path / "frames.jsonl").read_text().splitlines()[1])["files"]["camera"]
    with torch.no_grad():
        px = torch.from_numpy(siglip.preprocess(cam, 32))[None]
        patches = model(pixel_values=px).last_hidden_state[0].reshape(4, 4, 24)
    expected = patches.reshape(2, 2, 2, 2, 24).mean((1, 3)).reshape(4, 24)
    np.testing.assert_allclose(tokens[1], expected.numpy(), rtol=1e-5, atol=1e-5)


def test_preprocessing_matches_siglip_image_processor(ingest):
    from transformers.models.siglip.image_processing_pil_siglip import SiglipImageProcessorPil

    cam = json.loads((ingest.path / "frames.jsonl").read_text().splitlines()[0])["files"]["camera"]
    with Image.open(cam) as im:
        left = im.convert("RGB").crop((0, 0, im.width // 2, im.height))
    ref = SiglipImageProcessorPil(size={"height": 32, "width": 32})(
        images=left, return_tensors="np")["pixel_values"][0]
    np.testing.assert_allclose(siglip.preprocess(cam, 32), ref, atol=1e-5)


def test_demo_model_is_deterministic_and_grid_sets_token_count(ingest, tmp_path):
    cfg = TeacherConfig(grid=(4, 2), splits=["val"])
    parts_a, out_a = _run(cfg, ingest, tmp_path / "a")
    teacher.load_model.cache_clear()
    parts_b, _ = _run(cfg, ingest, tmp_path / "b")
    a = zarr.open_group(str(parts_a["2"][0] / "teacher.zarr"), mode="r")["tokens"][:]
    b = zarr.open_group(str(parts_b["2"][0] / "teacher.zarr"), mode="r")["tokens"][:]
    assert out_a["n_tokens"] == 8 and out_a["dim"] == cfg.demo.hidden_size
    np.testing.assert_array_equal(a, b)


def test_fingerprints_change_only_for_the_touched_sequence(ingest, siglip_dir):
    cfg = TeacherConfig(model_path=str(siglip_dir))
    before = teacher.partitions(cfg, {"ingest": ingest})
    cam = json.loads((ingest.path / "frames.jsonl").read_text().splitlines()[3])["files"]["camera"]
    st = os.stat(cam)
    os.utime(cam, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a touch alone changes nothing
    assert teacher.partitions(cfg, {"ingest": ingest}) == before
    image = np.array(Image.open(cam))
    image[0, 0] = 255 - image[0, 0]
    Image.fromarray(image).save(cam)                              # frame of sequence 2 retouched
    after = teacher.partitions(cfg, {"ingest": ingest})
    assert after["1"] == before["1"] and after["2"] != before["2"]
    other = teacher.partitions(TeacherConfig(model_path=str(siglip_dir), grid=(2, 2)),
                               {"ingest": ingest})
    assert other["1"] != after["1"]


def test_missing_model_directory_is_a_clear_error(ingest, tmp_path):
    cfg = TeacherConfig(model_path=str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="no config.json"):
        teacher.run_partition(cfg, {"ingest": ingest}, "1", tmp_path, tmp_path)

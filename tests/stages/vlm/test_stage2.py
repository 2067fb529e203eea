"""finetune -> decode through the stage functions, checkpoint completeness, and resume after a
real kill."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from artifacts.view import Artifact
from schemas.decode import DecodeConfig
from schemas.finetune import FinetuneConfig
from schemas.vlm import VlmConfig

VLM = VlmConfig(hidden_size=64)
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def stage_inputs(tiny_vlm):
    from stage2_synth import align_artifact, encoder_tokens, project_artifact, write_features

    root, cap, records, lm = tiny_vlm
    align = align_artifact(root / "align", 64)
    project = project_artifact(root / "project", records)
    feats = encoder_tokens(records, n_tokens=4)
    train = [i for i, r in enumerate(records) if r["split"] == "train"]
    test = [i for i, r in enumerate(records) if r["split"] == "test"]
    write_features(root / "ft_scratch" / "features.safetensors", feats[train])
    write_features(root / "dec_scratch" / "features-test.safetensors", feats[test])
    return root, {"captions": cap, "lm_prior": lm, "align": align, "project": project}, records


@pytest.fixture
def head_unimportable(monkeypatch):
    """What the paper's Stage 2 key leaves out (pipeline/registry.py `unread_code`, decision
    0247) cannot be imported: a route that used it would fail here instead of keeping a stale
    artifact."""
    import importlib.abc

    from pipeline.config import load_config
    from pipeline.registry import DEFAULT_TABLE

    cfg = load_config("demo", ["finetune.encoder=radar"]).config
    unread = {n for stage in ("finetune", "decode")
              for n in DEFAULT_TABLE.spec(stage).unread_code(cfg)}
    assert unread, "the paper route's key leaves nothing out: nothing to guard"

    def blocked(name):
        return any(name == u or name.startswith(u + ".") for u in unread)

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if blocked(name):
                raise ImportError(f"{name}: outside the paper Stage 2's code key")
            return None

    for name in [m for m in sys.modules if blocked(m)]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [Refuse(), *sys.meta_path])
    return unread


def _cfg(**kw):
    # the paper's Stage 2 (the frozen Stage-1 tokens); radar_detections: test_detection_tokens.py
    return FinetuneConfig(**{"encoder": "radar", "epochs": 2, "batch_size": 8, "lr": 3e-3,
                             "lora_r": 4, **kw})


def test_finetune_then_decode(stage_inputs, head_unimportable):
    from stages import decode, finetune

    root, inputs, records = stage_inputs
    out = finetune.run(_cfg(), inputs, root / "ft", root / "ft_scratch", vlm=VLM)
    assert out["metrics"]["loss_final"] < out["metrics"]["loss_first"]
    assert out["trainable_params"]["lora"] == 2 * (4 * 64 + 64 * 4 + 4 * 64 + 32 * 4)
    assert {p.name for p in (root / "ft").iterdir()} == {"adapter", "projector.safetensors",
                                                         "config.json"}
    assert (root / "ft" / "adapter" / "adapter_model.safetensors").is_file()

    inputs = {**inputs, "finetune": Artifact("finetune", "f" * 64, root / "ft", {"outputs": out})}
    dec = decode.run(DecodeConfig(max_new_tokens=40, batch_size=6), inputs, root / "dec",
                     root / "dec_scratch", vlm=VLM)
    test_ids = [r["frame_id"] for r in records if r["split"] == "test"]
    assert dec["n_frames"] == len(test_ids) and dec["format"] == "json"
    assert dec["token_norm_projector"] > 0 and dec["token_norm_embedding"] > 0
    for name in ("predictions.jsonl", "predictions_zeros.jsonl", "predictions_noise.jsonl"):
        rows = [json.loads(line) for line in open(root / "dec" / name)]
        assert [r["frame_id"] for r in rows] == test_ids
        assert all(isinstance(r["text"], str) for r in rows)
    assert sorted(p.name for p in (root / "dec").iterdir()) == sorted(dec["files"])  # no .tmp


def test_adapter_with_missing_key_is_refused(stage_inputs, tmp_path):
    from safetensors.torch import load_file, save_file

    from stages import finetune
    from stages.vlm.loading import load_vlm
    from stages.vlm.lora import load_adapter

    root, inputs, _ = stage_inputs
    if not (root / "ft" / "adapter").is_dir():
        finetune.run(_cfg(), inputs, root / "ft", root / "ft_scratch", vlm=VLM)
    broken = tmp_path / "adapter"
    broken.mkdir()
    (broken / "adapter_config.json").write_text((root / "ft/adapter/adapter_config.json").read_text())
    tensors = load_file(str(root / "ft/adapter/adapter_model.safetensors"))
    dropped = sorted(tensors)[0]
    save_file({k: v for k, v in tensors.items() if k != dropped}, str(broken / "adapter_model.safetensors"))
    model, _ = load_vlm(inputs["lm_prior"].file("model"), inputs["lm_prior"].file("tokenizer"))
    with pytest.raises(ValueError, match="missing 1 LoRA keys"):
        load_adapter(model, str(broken))
    model, _ = load_vlm(inputs["lm_prior"].file("model"), inputs["lm_prior"].file("tokenizer"))
    assert load_adapter(model, str(root / "ft" / "adapter")) is not None


def test_decode_merges_the_adapter_into_the_same_function(stage_inputs):
    """decode folds the LoRA deltas into the base weights: the logits equal the adapter's own,
    and differ from the bare LM's, so the merge is neither a no-op nor a change of model."""
    from stages import finetune
    from stages.vlm.loading import load_vlm
    from stages.vlm.lora import load_adapter

    root, inputs, _ = stage_inputs
    if not (root / "ft" / "adapter").is_dir():
        finetune.run(_cfg(), inputs, root / "ft", root / "ft_scratch", vlm=VLM)
    dirs = inputs["lm_prior"].file("model"), inputs["lm_prior"].file("tokenizer")
    bare, _ = load_vlm(*dirs)
    adapted = load_adapter(load_vlm(*dirs)[0], str(root / "ft" / "adapter"))
    merged = load_adapter(load_vlm(*dirs)[0], str(root / "ft" / "adapter")).merge_and_unload()
    assert not any("lora_" in n for n, _ in merged.named_parameters())
    ids = torch.randint(3, bare.config.text_config.vocab_size, (2, 12))
    with torch.no_grad():
        want = adapted(input_ids=ids).logits
        got = merged(input_ids=ids).logits
        base = bare(input_ids=ids).logits
    assert torch.allclose(got, want, atol=1e-5)
    assert (base - want).abs().max() > 1e-3


def test_resume_after_kill_matches_uninterrupted_run(stage_inputs):
    from safetensors.torch import load_file

    from stages import finetune

    root, inputs, _ = stage_inputs
    cfg = _cfg(epochs=3, checkpoint_steps=2)
    scratch = root / "kill_scratch"
    scratch.mkdir()
    os.link(root / "ft_scratch" / "features.safetensors", scratch / "features.safetensors")
    job = finetune.prepare_job(cfg, inputs, root / "ft_killed", scratch, VLM)
    (scratch / "job.json").write_text(json.dumps(job))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "PIPELINE_PROGRESS": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "stages.finetune", str(scratch / "job.json")],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = scratch / "ckpt" / "checkpoint.json"
    deadline = time.time() + 90
    while time.time() < deadline and proc.poll() is None:
        if manifest.exists() and json.loads(manifest.read_text())["step"] >= 2:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    killed_at = json.loads(manifest.read_text())["step"]
    assert 2 <= killed_at < 18, "the run should be killed mid-training"

    resumed = finetune.train_job(job)
    assert resumed["metrics"]["resumed_from_step"] == killed_at
    # an uninterrupted run over the same job gives the same weights
    scratch2 = root / "straight_scratch"
    scratch2.mkdir()
    job2 = {**job, "out": str(root / "ft_straight"), "scratch": str(scratch2)}
    finetune.train_job(job2)
    a = load_file(str(root / "ft_killed" / "projector.safetensors"))
    b = load_file(str(root / "ft_straight" / "projector.safetensors"))
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)


def test_camera_baseline_end_to_end(stage_inputs, tmp_path):
    """encoder: camera trains a ResNet-18 + fresh projector (no Stage 1); decode runs it and
    its swap test replaces the image."""
    from stage2_synth import camera_ingest_artifact

    from stages import decode, finetune

    root, inputs, records = stage_inputs
    inputs = {**inputs, "ingest": camera_ingest_artifact(tmp_path / "ingest", records)}
    cfg = _cfg(encoder="camera", epochs=1, camera_size=(16, 32))
    out = finetune.run(cfg, inputs, tmp_path / "ft", tmp_path / "ft_scratch", vlm=VLM)
    assert out["encoder"] == "camera" and out["n_tokens"] == 16
    counts = out["trainable_params"]
    assert counts["total"] > counts["lora"] + counts["projector"] + 11_000_000  # the ResNet-18
    assert (tmp_path / "ft" / "encoder.safetensors").is_file()

    inputs = {**inputs, "finetune": Artifact("finetune", "f" * 64, tmp_path / "ft", {"outputs": out})}
    dec = decode.run(DecodeConfig(max_new_tokens=6, batch_size=8), inputs, tmp_path / "dec",
                     tmp_path / "dec_scratch", vlm=VLM)
    assert dec["n_frames"] == 16 and dec["token_norm_projector"] > 0
    for name in dec["files"]:
        rows = [json.loads(line) for line in open(tmp_path / "dec" / name)]
        assert len(rows) == 16 and all(isinstance(r["text"], str) for r in rows)


def test_radar_from_scratch_end_to_end(stage_inputs, tmp_path):
    """encoder: radar_scratch (claim C7's "no alignment"): Stage 1's architecture with fresh
    weights, trained end to end in Stage 2; decode loads the trained encoder, not Stage 1's."""
    from safetensors.torch import load_file

    from stages import decode, finetune

    root, inputs, records = stage_inputs
    cfg = _cfg(encoder="radar_scratch", epochs=1)
    out = finetune.run(cfg, inputs, tmp_path / "ft", tmp_path / "ft_scratch", vlm=VLM)
    assert out["encoder"] == "radar_scratch"
    counts = out["trainable_params"]
    assert counts["total"] > counts["lora"] + counts["projector"] + 1_000_000  # the ResNet-18
    trained = load_file(str(tmp_path / "ft" / "encoder.safetensors"))
    stage1 = load_file(str(inputs["align"].file("encoder.safetensors")))
    key = next(k for k in trained if k.endswith("weight") and trained[k].ndim == 4)
    assert not torch.allclose(trained[key], stage1["encoder." + key])  # not Stage 1's weights

    inputs = {**inputs, "finetune": Artifact("finetune", "f" * 64, tmp_path / "ft", {"outputs": out})}
    dec = decode.run(DecodeConfig(max_new_tokens=6, batch_size=8), inputs, tmp_path / "dec",
                     tmp_path / "dec_scratch", vlm=VLM)
    assert dec["n_frames"] > 0 and len(dec["files"]) == 3


def test_radar_tuned_starts_from_stage1_and_trains_it(stage_inputs, tmp_path):
    """encoder: radar_tuned: Stage 1's encoder and projector as the start, trained on in Stage 2;
    decode runs the tuned encoder."""
    from safetensors.torch import load_file

    from stages import decode, finetune

    root, inputs, records = stage_inputs
    out = finetune.run(_cfg(encoder="radar_tuned", epochs=1, lr=1e-4), inputs, tmp_path / "ft",
                       tmp_path / "ft_scratch", vlm=VLM)
    assert out["encoder"] == "radar_tuned"
    tuned = load_file(str(tmp_path / "ft" / "encoder.safetensors"))
    stage1 = load_file(str(inputs["align"].file("encoder.safetensors")))
    convs = [k for k in tuned if k.endswith("weight") and tuned[k].ndim == 4]
    moved = [float((tuned[k] - stage1["encoder." + k]).abs().max()) for k in convs]
    assert max(moved) > 0                                    # trained
    assert all(torch.allclose(tuned[k], stage1["encoder." + k], atol=0.05) for k in convs)

    inputs = {**inputs, "finetune": Artifact("finetune", "f" * 64, tmp_path / "ft", {"outputs": out})}
    dec = decode.run(DecodeConfig(max_new_tokens=6, batch_size=8), inputs, tmp_path / "dec",
                     tmp_path / "dec_scratch", vlm=VLM)
    assert dec["n_frames"] > 0 and len(dec["files"]) == 3


def test_val_split_caption_loss_is_recorded_every_epoch(stage_inputs):
    from stage2_synth import encoder_tokens, write_features

    from stages import finetune

    root, inputs, records = stage_inputs
    train_idx = [i for i, r in enumerate(records) if r["split"] == "train"]
    val_idx = train_idx[-8:]                      # these train frames become the val split
    relabelled = [{**r, "split": "val"} if i in val_idx else r for i, r in enumerate(records)]
    cap_dir = root / "captions_val"
    cap_dir.mkdir()
    (cap_dir / "captions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in relabelled))
    caps = Artifact("captions", "v" * 64, cap_dir, inputs["captions"].manifest)
    feats = encoder_tokens(records, n_tokens=4)
    scratch = root / "val_scratch"
    write_features(scratch / "features.safetensors", feats[train_idx[:-8]])
    write_features(scratch / "features_val.safetensors", feats[val_idx])

    out = finetune.run(_cfg(epochs=3), {**inputs, "captions": caps}, root / "ft_val", scratch,
                       vlm=VLM)
    losses, m = out["val_losses"], out["metrics"]
    assert len(losses) == 3 and all(v > 0 for v in losses)
    assert m["val_loss_final"] == losses[-1] and m["val_loss_first_epoch"] == losses[0]
    assert m["val_loss_best"] == min(losses) and m["val_best_epoch"] == losses.index(min(losses)) + 1
    assert losses[-1] < losses[0]                 # what it learns holds on unseen frames

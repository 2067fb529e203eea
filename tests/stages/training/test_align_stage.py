"""The `align` stage: loss falls, diagnostics, artifact round trip, SIGKILL resume, DDP."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from align_fixture import build_fixture
from schemas.align import AlignConfig, AlignOutputs
from schemas.vlm import VlmConfig
from stages import align
from stages.training import probes
from stages.training.checkpoint import load_align, load_checkpoint
from test_checkpoints import assert_no_pickle

REPO = Path(__file__).resolve().parents[3]
METRIC_KEYS = {"val_loss_initial", "val_loss_final", "val_loss_mean_baseline", "probe_count_rmse",
               "probe_count_rmse_mean_baseline", "probe_bus_truck_acc", "token_norm_projector",
               "token_norm_embedding"}


def _dirs(root: Path, name: str) -> tuple[Path, Path]:
    out, scratch = root / f"{name}-out", root / f"{name}-scratch"
    out.mkdir()
    scratch.mkdir()
    return out, scratch


def test_loss_and_schedule():
    y = torch.randn(2, 4, 8)
    assert float(align.alignment_loss(y, y)) == pytest.approx(0.0, abs=1e-6)
    assert float(align.alignment_loss(-y, y)) == pytest.approx(float((4 * y ** 2).mean()) + 2.0,
                                                               rel=1e-5)
    lrs = [align.lr_factor(s, 100, 10) for s in range(100)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert lrs[99] < 0.01 and all(a >= b for a, b in zip(lrs[9:], lrs[10:]))


def test_stage1_loss_falls_and_the_artifact_reloads(artifacts_small, tmp_path):
    out, scratch = _dirs(tmp_path, "a")
    cfg = AlignConfig(epochs=3, batch_size=8, lr=3e-3)
    outputs = align.run(cfg, artifacts_small, out, scratch, vlm=VlmConfig(hidden_size=32))
    AlignOutputs.model_validate(outputs)
    m = outputs["metrics"]
    assert METRIC_KEYS <= set(m)
    assert not [k for k in m if k.startswith("val_position")]   # no position loss by default
    assert m["val_loss_final"] < 0.5 * m["val_loss_initial"]
    assert m["probe_count_rmse"] < m["probe_count_rmse_mean_baseline"]
    assert m["token_norm_embedding"] is None            # no VLM directory in this test
    assert m["token_norm_projector"] == pytest.approx(np.sqrt(32), rel=0.05)  # LayerNorm'd
    assert outputs["steps"] == 3 * (48 // 8) and outputs["n_tokens"] == 4

    encoder, projector, config = load_align(out)
    assert config["projector"]["hidden"] == 32 and config["encoder"]["in_channels"] == 5
    x = torch.randn(2, 5, 32, 32)
    tensors, _ = load_checkpoint(scratch)
    model = align.build_model(config)
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    model.eval()
    with torch.no_grad():
        assert torch.allclose(projector(encoder(x)), model.projector(model.encoder(x)))
    assert_no_pickle(out)
    assert_no_pickle(scratch)


def test_plan_checks_token_counts(artifacts_small, tmp_path):
    job = align.plan(AlignConfig(pool="xattn"), artifacts_small, tmp_path, VlmConfig())
    assert job["model"]["encoder"]["n_queries"] == 4   # one query per teacher token
    assert len(job["train_ids"]) == 48 and len(job["val_ids"]) == 16
    with pytest.raises(ValueError, match="not divisible by align.nproc"):
        align.plan(AlignConfig(batch_size=5, nproc=2), artifacts_small, tmp_path, VlmConfig())


def test_ridge_probe_recovers_a_linear_signal():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 20))
    y = x @ rng.normal(size=20) + 3.0
    groups = np.repeat(np.arange(8), 25)
    pred = probes.ridge_probe(x[:150], y[:150], x[150:], groups[:150])
    assert np.sqrt(np.mean((pred - y[150:]) ** 2)) < 0.2 * y.std()


def test_probe_metrics_beat_their_baselines_on_a_readable_signal():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(240, 12))
    count = np.clip(np.round(2 + x[:, 0] * 1.5), 0, None)
    truck = (x[:, 1] > 0.3).astype(float)
    y = np.stack([count, truck], 1)
    groups = np.repeat(np.arange(8), 20)
    m = probes.probe_metrics(x[:160], y[:160], x[160:], y[160:], groups)
    assert m["probe_count_rmse"] < 0.5 * m["probe_count_rmse_mean_baseline"]
    assert m["probe_bus_truck_acc"] > m["probe_bus_truck_acc_majority_baseline"] + 0.1
    noise = probes.probe_metrics(rng.normal(size=(160, 12)), y[:160],
                                 rng.normal(size=(80, 12)), y[160:], groups)
    assert noise["probe_count_rmse"] > 0.8 * noise["probe_count_rmse_mean_baseline"]


def test_token_norm_of_the_vlm_embedding(tmp_path, artifacts_small):
    emb = torch.randn(10, 16)
    save_file({"model.language_model.embed_tokens.weight": emb, "other": torch.zeros(2)},
              str(tmp_path / "model.safetensors"))
    assert probes.embedding_norm(tmp_path) == pytest.approx(float(emb.norm(dim=1).mean()),
                                                            rel=1e-5)
    assert probes.embedding_norm(None) is None
    (tmp_path / "config.json").write_text(json.dumps({"text_config": {"hidden_size": 16}}))
    assert align.vlm_model_dir(VlmConfig(path=str(tmp_path), hidden_size=16)) == tmp_path
    with pytest.raises(ValueError, match="vlm.hidden_size is 128 but .* says hidden_size 16"):
        align.vlm_model_dir(VlmConfig(path=str(tmp_path), hidden_size=128))
    assert align.vlm_model_dir(VlmConfig(hidden_size=16)) is None     # demo LM: not an input


def _state(scratch: Path) -> dict:
    tensors, _ = load_checkpoint(scratch)
    return {k: v for k, v in tensors.items() if k.startswith("model.")}


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1",
            "PIPELINE_PROGRESS": "0"}


def test_sigkill_mid_training_resumes_from_the_last_checkpoint(tmp_path):
    arts = build_fixture(tmp_path / "store", frames_per_seq=16, shape=(5, 16, 16))
    cfg = AlignConfig(epochs=8, batch_size=8, checkpoint_every=2)
    vlm = VlmConfig(hidden_size=16)
    out, scratch = _dirs(tmp_path, "killed")
    job = align.plan(cfg, arts, scratch, vlm)
    (scratch / "job.json").write_text(json.dumps(job))
    proc = subprocess.Popen([sys.executable, "-m", "stages.align", str(scratch / "job.json")],
                            cwd=REPO, env=_env(), stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    killed_at = None
    while time.monotonic() < deadline and proc.poll() is None:
        manifest = scratch / "checkpoint.json"
        if manifest.exists() and json.loads(manifest.read_text())["step"] >= 2:
            proc.send_signal(signal.SIGKILL)
            killed_at = json.loads(manifest.read_text())["step"]
            break
        time.sleep(0.02)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "training finished before it could be killed"
    assert 2 <= killed_at < 48

    outputs = align.run(cfg, arts, out, scratch, vlm=vlm)
    meta = json.loads((scratch / "checkpoint.json").read_text())
    assert meta["resumed_from"] and meta["resumed_from"][0] >= killed_at
    assert meta["done"] and outputs["steps"] == 48

    # The resumed run ends where an uninterrupted one does (the epoch order is seeded).
    out2, scratch2 = _dirs(tmp_path, "straight")
    align.run(cfg, arts, out2, scratch2, vlm=vlm)
    a, b = _state(scratch), _state(scratch2)
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), rtol=1e-3, atol=1e-4), k


def test_two_ddp_processes_match_one_on_the_same_global_batch(tmp_path):
    from stages.training.seed import seed_everything

    arts = build_fixture(tmp_path / "store", frames_per_seq=16, shape=(5, 16, 16))
    vlm = VlmConfig(hidden_size=16)
    results = {}
    for nproc in (1, 2):
        out, scratch = _dirs(tmp_path, f"n{nproc}")
        # fp32: the comparison is of data parallelism, not of bf16 rounding
        cfg = AlignConfig(epochs=1, batch_size=16, nproc=nproc, precision="float32")
        results[nproc] = (align.run(cfg, arts, out, scratch, vlm=vlm), _state(scratch))
    (o1, s1), (o2, s2) = results[1], results[2]
    assert o1["steps"] == o2["steps"] == 3
    assert o2["metrics"]["val_loss_final"] == pytest.approx(o1["metrics"]["val_loss_final"],
                                                            rel=1e-2)
    # One-step gradients agree to ~1e-5, but Adam amplifies rounding differences in near-zero
    # gradients step after step; so a short run (3 steps), and the distance between the two
    # runs is compared with how far training moved the weights.
    seed_everything(0)
    init = align.build_model(json.loads((tmp_path / "n1-scratch" / "job.json").read_text())["model"])
    w0 = torch.cat([v.float().flatten() for k, v in init.state_dict().items()
                    if "num_batches" not in k])
    flat = lambda s: torch.cat([s["model." + k].float().flatten()  # noqa: E731
                                for k in init.state_dict() if "num_batches" not in k])
    w1, w2 = flat(s1), flat(s2)
    drift, moved = float((w2 - w1).norm()), float((w1 - w0).norm())
    assert drift < 0.05 * moved

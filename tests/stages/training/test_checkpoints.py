"""safetensors checkpoints: round trips, crash consistency, and no pickle anywhere."""
from __future__ import annotations

import json
import zipfile

import pytest
import torch

from stages.training.checkpoint import (load_checkpoint, restore_training_state, save_checkpoint,
                                        training_state)


def _model_and_opt():
    model = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.BatchNorm1d(3))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    model(torch.randn(8, 4)).sum().backward()
    opt.step()
    return model, opt


def assert_no_pickle(path):
    """Every file is JSON or safetensors: no pickle stream, no torch.save zip archive."""
    from safetensors import safe_open

    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        head = f.read_bytes()[:2]
        assert head[:1] != b"\x80", f"{f} looks like a pickle"
        assert not zipfile.is_zipfile(f), f"{f} is a zip (torch.save) archive"
        if f.suffix == ".json":
            json.loads(f.read_text())
        else:
            assert f.suffix == ".safetensors", f"unexpected file {f}"
            with safe_open(str(f), "pt") as st:
                assert list(st.keys())


def test_training_state_round_trip(tmp_path):
    model, opt = _model_and_opt()
    save_checkpoint(tmp_path, 7, training_state(model, opt), {"history": [1.5]})
    fresh, fresh_opt = _model_and_opt()
    tensors, meta = load_checkpoint(tmp_path)
    restore_training_state(fresh, fresh_opt, tensors)
    assert meta["step"] == 7 and meta["history"] == [1.5]
    for a, b in zip(model.state_dict().values(), fresh.state_dict().values()):
        assert torch.equal(a, b)
    sa, sb = opt.state_dict()["state"], fresh_opt.state_dict()["state"]
    assert all(torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"]) for i in sa)
    assert_no_pickle(tmp_path)


def test_only_the_current_checkpoint_is_kept_and_mismatch_is_detected(tmp_path):
    model, opt = _model_and_opt()
    save_checkpoint(tmp_path, 1, training_state(model, opt), {})
    save_checkpoint(tmp_path, 2, training_state(model, opt), {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.json", "ckpt-00000002.safetensors"]
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    meta["step"] = 3
    (tmp_path / "checkpoint.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="holds step 2"):
        load_checkpoint(tmp_path)
    assert load_checkpoint(tmp_path / "nothing-here") is None


def test_a_checkpoint_with_non_finite_values_is_never_resumed(tmp_path, capsys):
    model, opt = _model_and_opt()
    state = training_state(model, opt)
    save_checkpoint(tmp_path, 3, state, {"losses": [1.0]})
    assert load_checkpoint(tmp_path) is not None
    bad = {k: v.clone() for k, v in state.items()}
    name = next(k for k, v in bad.items() if v.is_floating_point() and v.numel() > 1)
    bad[name].view(-1)[0] = float("nan")
    save_checkpoint(tmp_path, 4, bad, {"losses": [float("nan")]})
    assert load_checkpoint(tmp_path) is None
    assert f"non-finite values ({name})" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # removed: a later run starts over, not from NaN


def test_a_forced_run_gets_an_empty_scratch_dir(tmp_path):
    from artifacts.store import Store

    store = Store(tmp_path)
    scratch = store.scratch_dir("align", "k" * 64)
    (scratch / "checkpoint.json").write_text("{}")
    assert store.scratch_dir("align", "k" * 64) == scratch and any(scratch.iterdir())
    assert not any(store.scratch_dir("align", "k" * 64, fresh=True).iterdir())

"""Checkpoints as safetensors plus a JSON manifest: never pickle (stores are shared, and
unpickling a colleague's file runs their code), so `torch.load` is never called.

Training checkpoints (in a stage's `scratch/`): `ckpt-<step>.safetensors` holds the model and
optimizer tensors; `checkpoint.json` (written last, atomically) names the current file and
carries step, loss history and config. A kill at any moment leaves either the previous
consistent pair or the new one.

Final Stage 1 weights (in `align`'s artifact): `encoder.safetensors` with `encoder.*`,
`projector.*` and `head.*` tensors, and `config.json` describing how to rebuild the modules.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

MANIFEST = "checkpoint.json"


def _replace_or_clean(tmp: str, path: Path, write) -> None:  # noqa: ANN001
    """Run `write(tmp)`, then rename tmp over `path`; on any failure (a full disk) remove tmp."""
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, obj: Any) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")

    def write(name: str) -> None:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())

    _replace_or_clean(tmp, path, write)


def save_tensors_atomic(path: Path, tensors: dict, metadata: dict[str, str] | None = None) -> None:
    from safetensors.torch import save_file

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    _replace_or_clean(tmp, path, lambda name: save_file(
        {k: v.detach().contiguous() for k, v in tensors.items()}, name, metadata=metadata))


def optimizer_tensors(optimizer) -> dict:
    """The optimizer's per-parameter state (AdamW moments, step) as `optim.<idx>.<name>`."""
    return {f"optim.{idx}.{name}": value
            for idx, state in optimizer.state_dict()["state"].items()
            for name, value in state.items()}


def restore_optimizer(optimizer, tensors: dict) -> None:
    """Inverse of `optimizer_tensors` (other keys are ignored). Hyper-parameters come from the
    config (and the learning-rate schedule from the step), so only per-parameter state is kept."""
    sd = optimizer.state_dict()
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, idx, name = key.split(".", 2)
            state.setdefault(int(idx), {})[name] = value
    sd["state"] = state
    optimizer.load_state_dict(sd)


def training_state(model, optimizer) -> dict:
    """Model state and AdamW moments as one flat name → tensor dict."""
    return {**{f"model.{k}": v for k, v in model.state_dict().items()},
            **optimizer_tensors(optimizer)}


def restore_training_state(model, optimizer, tensors: dict) -> None:
    """Inverse of `training_state`."""
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")},
                          strict=True)
    restore_optimizer(optimizer, tensors)


def save_checkpoint(scratch: Path, step: int, tensors: dict, meta: dict) -> None:
    """Write `ckpt-<step>.safetensors`, then the manifest naming it, then drop older files."""
    scratch = Path(scratch)
    name = f"ckpt-{step:08d}.safetensors"
    save_tensors_atomic(scratch / name, tensors, metadata={"step": str(step)})
    write_json_atomic(scratch / MANIFEST, {**meta, "step": step, "file": name})
    for old in scratch.glob("ckpt-*.safetensors"):
        if old.name != name:
            old.unlink(missing_ok=True)


def load_checkpoint(scratch: Path) -> tuple[dict, dict] | None:
    """(tensors, manifest) of the last complete checkpoint in `scratch`, or None.

    A checkpoint holding a non-finite value (a run that diverged, a damaged file) is never
    resumed: it is removed with a note and None returned, so training starts over. (A forced
    run gets an emptied scratch directory from the runner, so never resumes at all.)"""
    from safetensors import safe_open
    from safetensors.torch import load_file

    manifest_path = Path(scratch) / MANIFEST
    if not manifest_path.exists():
        return None
    try:
        meta = json.loads(manifest_path.read_text())
        path = Path(scratch) / meta["file"]
        with safe_open(str(path), "pt") as f:
            stored_step = int((f.metadata() or {}).get("step", -1))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{manifest_path}: unreadable checkpoint ({e})") from e
    if stored_step != meta["step"]:
        raise ValueError(f"{path}: holds step {stored_step}, {manifest_path} says {meta['step']}")
    tensors = load_file(str(path))
    bad = next((k for k, v in tensors.items() if v.is_floating_point() and not v.isfinite().all()),
               None)
    if bad is not None:
        print(f"note: {path} (step {meta['step']}) holds non-finite values ({bad}); not "
              f"resuming from it, training starts over", file=sys.stderr)
        manifest_path.unlink(missing_ok=True)
        path.unlink(missing_ok=True)
        return None
    return tensors, meta


def save_align(out: Path, encoder, projector, head, config: dict) -> None:
    """The `align` artifact's `encoder.safetensors` + `config.json`."""
    tensors = {}
    for prefix, module in (("encoder", encoder), ("projector", projector), ("head", head)):
        tensors.update({f"{prefix}.{k}": v for k, v in module.state_dict().items()})
    save_tensors_atomic(Path(out) / "encoder.safetensors", tensors)
    write_json_atomic(Path(out) / "config.json", config)


def build_align_modules(config: dict):
    """(RadarEncoder, Projector, AlignHead) with fresh weights, shaped as `config` says."""
    from stages.nn.align_head import AlignHead
    from stages.nn.projector import Projector
    from stages.nn.radar_encoder import RadarEncoder

    e, p, h = config["encoder"], config["projector"], config["head"]
    encoder = RadarEncoder(e["in_channels"], pool=e["pool"], grid=tuple(e["grid"]),
                           n_queries=e["n_queries"], output_stride=e.get("output_stride", 32))
    projector = Projector(p["in_dim"], p["hidden"], p["output_norm"])
    head = AlignHead(h["hidden"], h["teacher_dim"])
    return encoder, projector, head


def load_align(artifact_dir: Path):
    """The Stage 1 radar encoder and projector from an `align` artifact directory.

    Returns (encoder, projector, config): modules in eval mode on CPU, the alignment head
    dropped, and `config.json` as a dict (channels, input shape, token count, hidden size, ...).
    """
    from safetensors.torch import load_file

    artifact_dir = Path(artifact_dir)
    cfg_path = artifact_dir / "config.json"
    try:
        config = json.loads(cfg_path.read_text())
        encoder, projector, _ = build_align_modules(config)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{cfg_path}: not a valid align config ({e})") from e
    tensors = load_file(str(artifact_dir / "encoder.safetensors"))
    for prefix, module in (("encoder.", encoder), ("projector.", projector)):
        state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        missing, unexpected = module.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(f"{artifact_dir / 'encoder.safetensors'}: {prefix[:-1]} weights do "
                             f"not match config.json (missing {missing[:3]}, "
                             f"unexpected {unexpected[:3]})")
    return encoder.eval(), projector.eval(), config

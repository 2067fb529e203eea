"""Stage 2 weights, safetensors only. The published form is what `decode` loads: `adapter/`
(peft `save_pretrained`), `projector.safetensors` and, for the camera baseline whose encoder is
trained, `encoder.safetensors`. Resumable training checkpoints go through
`stages.training.checkpoint` as one flat tensor dict of the trainable state."""
from __future__ import annotations

from pathlib import Path


def save_weights(captioner, out: Path) -> None:
    from stages.training.checkpoint import save_tensors_atomic

    out.mkdir(parents=True, exist_ok=True)
    captioner.lm.save_pretrained(str(out / "adapter"), safe_serialization=True)
    _portable_adapter(out / "adapter")
    save_tensors_atomic(out / "projector.safetensors", captioner.projector.state_dict())
    if captioner.encoder is not None:
        save_tensors_atomic(out / "encoder.safetensors", captioner.encoder.state_dict())


def portable_name(path: str) -> str:
    """A model directory named without the machine's absolute path: `<stage>/<key>/<dir>` for
    an artifact of a store (e.g. `lm_prior/<key>/model`), else the directory's own name."""
    parts = Path(path).parts
    if "objects" in parts:
        i = len(parts) - 1 - parts[::-1].index("objects")
        if len(parts) > i + 2:
            return "/".join(parts[i + 1:])
    return Path(path).name


def _portable_adapter(adapter: Path) -> None:
    """peft writes the base model's absolute path into adapter_config.json and README.md; name
    it portably instead (same key, same bytes in every store: docs/store.md §1.4). `decode`
    attaches the adapter to the model it loads itself, so the name is documentation only."""
    import json

    from stages.common.jsonl import write_text

    config_path = adapter / "adapter_config.json"
    config = json.loads(config_path.read_text())
    base = config.get("base_model_name_or_path")
    if not base or not Path(base).is_absolute():
        return
    name = portable_name(base)
    config["base_model_name_or_path"] = name
    write_text(config_path, json.dumps(config, indent=2, sort_keys=True) + "\n")
    readme = adapter / "README.md"
    if readme.is_file():
        write_text(readme, readme.read_text().replace(base, name))


def trainable_state(captioner) -> dict:
    """Everything training changes: trainable parameters, plus the trained encoder's buffers
    (BatchNorm statistics); the frozen VLM is not stored."""
    state = {n: p for n, p in captioner.named_parameters() if p.requires_grad}
    if captioner.encoder is not None:
        state.update({f"encoder.{n}": b for n, b in captioner.encoder.named_buffers()})
    return state


def restore_trainable_state(captioner, tensors: dict, source: str) -> None:
    expected = trainable_state(captioner)
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise ValueError(f"{source}: checkpoint lacks {len(missing)} trainable tensors, "
                         f"e.g. {missing[0]}")
    import torch

    with torch.no_grad():
        for name, t in expected.items():
            t.copy_(tensors[name])

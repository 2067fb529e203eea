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
    save_tensors_atomic(out / "projector.safetensors", captioner.projector.state_dict())
    if captioner.encoder is not None:
        save_tensors_atomic(out / "encoder.safetensors", captioner.encoder.state_dict())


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

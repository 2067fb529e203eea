"""`teacher` stage: frozen SigLIP patch tokens of the front camera, pooled to the radar grid."""
from __future__ import annotations

from .base import Outputs, Section


class TeacherConfig(Section):
    model_path: str | None = None  # local SigLIP directory (paper); None = small config (demo)
    grid: tuple[int, int] = (4, 4)
    batch_size: int = 16


class TeacherOutputs(Outputs):
    dim: int
    n_tokens: int

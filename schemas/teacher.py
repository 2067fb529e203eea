"""`teacher` stage: frozen SigLIP patch tokens of the front camera, pooled to the radar grid."""
from __future__ import annotations

from pydantic import Field

from .base import Outputs, Section


class SiglipDemoConfig(Section):
    """A small `SiglipVisionConfig` for the demo profile (no weights can be downloaded)."""

    image_size: int = 128          # objects 40 m away are ~3 px wide here, sub-pixel at 64
    patch_size: int = 8
    hidden_size: int = 64
    intermediate_size: int = 128
    num_hidden_layers: int = 2
    num_attention_heads: int = 2


class TeacherConfig(Section):
    model_path: str | None = None  # local SigLIP directory (paper); None = small config (demo)
    grid: tuple[int, int] = (4, 4)  # pooled token grid: 4×4 = 16 (avg pool), 8×4 = 32 (x-attn)
    batch_size: int = 16
    splits: list[str] = Field(default_factory=lambda: ["train", "val"])  # only these are aligned
    seed: int = 0  # initialises the demo model (model_path None)
    demo: SiglipDemoConfig = Field(default_factory=SiglipDemoConfig)


class TeacherOutputs(Outputs):
    dim: int
    n_tokens: int
    grid: list[int]
    n_frames: int

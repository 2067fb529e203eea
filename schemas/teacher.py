"""`teacher` stage: frozen SigLIP patch tokens of the front camera, pooled to the radar grid."""
from __future__ import annotations

from pydantic import Field

from .base import BatchSize, GridSide, ImageSize, Outputs, Section, Seed


class SiglipDemoConfig(Section):
    """A small `SiglipVisionConfig` for the demo profile (no weights can be downloaded)."""

    image_size: ImageSize = 128  # objects 40 m away are ~3 px wide here, sub-pixel at 64
    patch_size: int = Field(8, ge=1, le=1024)
    hidden_size: int = Field(64, ge=1, le=65_536)
    intermediate_size: int = Field(128, ge=1, le=262_144)
    num_hidden_layers: int = Field(2, ge=1, le=256)
    num_attention_heads: int = Field(2, ge=1, le=256)


class TeacherConfig(Section):
    model_path: str | None = None  # local SigLIP directory (paper); None = small config (demo)
    # pooled token grid: 4×4 = 16 (avg pool), 8×4 = 32 (x-attn)
    grid: tuple[GridSide, GridSide] = (4, 4)
    batch_size: BatchSize = 16
    splits: list[str] = Field(default_factory=lambda: ["train", "val"])  # only these are aligned
    seed: Seed = 0  # initialises the demo model (model_path None)
    demo: SiglipDemoConfig = Field(default_factory=SiglipDemoConfig)


class TeacherOutputs(Outputs):
    dim: int
    n_tokens: int
    grid: list[int]
    n_frames: int
    bad_frames: list[dict] = []     # {"frame_id", "file", "reason"}: camera unusable, tokens NaN

"""`detect` stage: trains a DETR-style set-prediction head on the Stage-1 radar encoder
(issue 13); `detect_predict` (schemas/detect_predict.py) predicts with it."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from .base import BatchSize, Decay, Epochs, Fraction, LearningRate, Outputs, Procs, Section, \
    Seed, Steps

Width = Annotated[int, Field(ge=8, le=65_536)]      # channels of a layer
Small = Annotated[int, Field(ge=1, le=1024)]        # queries, layers, heads
Weight = Annotated[float, Field(gt=0, le=1000)]     # loss weights


class DetectConfig(Section):
    # On: the demo's Stage 2 reads the head's set predictions (`finetune.encoder:
    # radar_detections`, decision 0233), and `score` reports the head beside the captions.
    enabled: bool = True
    # Memory the head attends to: map = layer4 cells before pooling; tokens = the pooled radar
    # tokens the VLM sees (before the projector); pyramid = layer2 + layer3 + layer4 cells; fine =
    # layer1 + the pyramid (layer1 has 4x layer2's cells: finer reference points).
    # Chosen on the val split (decision 0190).
    features: Literal["map", "tokens", "pyramid", "fine"] = "pyramid"
    # A finer map the box read-out samples around each query's reference point (not attended
    # to): stem = conv1's stride-2 map, layer1 = stride 4 (decision 0193); input = the
    # standardised radar frame itself, its range x azimuth bins (decision 0194).
    local: Literal["none", "stem", "layer1", "input"] = "input"
    window: Annotated[int, Field(ge=1, le=15)] = 7   # cells per side of the sampled patch (0194)
    # Where the queries start: cells = the memory cells the dense read-out finds most
    # object-like (decision 0193); peaks = the strongest local maxima of the radar frame's
    # power, at bin precision (needs local: input; decision 0219).
    proposals: Literal["cells", "peaks"] = "peaks"
    dense_loss: bool = False  # with peaks: still train the cells' dense read-out (auxiliary)
    peak_score: bool = True   # with peaks: the query content also embeds the peak's row z-score
    # with peaks: each range row's level is the train rows' mean (train) or the frame's own row
    # median (frame: a weather's raised noise floor does not raise every peak); both: ranked
    # from the train mean, the query embeds both z-scores (decision 0220)
    peak_floor: Literal["train", "frame", "both"] = "train"
    # train only on the objects the frame shows: those whose 3 x 3 bins reach this row z-score
    # (against the train rows, the peaks' floor); null: every object in the FOV or region (0221)
    target_min_z: float | None = Field(2.0, ge=-10, le=50)
    finetune_encoder: bool = False   # True: train the encoder too (at encoder_lr)
    encoder_lr: LearningRate = 1e-4
    d_model: Width = 128
    n_queries: Small = 48                # at most this many objects per frame (decision 0224)
    layers: Small = 2                    # decoder layers (decision 0193)
    heads: Small = 4
    ffn: Width = 256
    dropout: float = Field(0.0, ge=0, lt=1)
    epochs: Epochs = 8                   # 296 demo steps: the 2-min budget (decisions 0192, 0193)
    batch_size: BatchSize = 64           # global batch (split over nproc ranks)
    lr: LearningRate = 1e-3
    weight_decay: Decay = 1e-4
    warmup_frac: Fraction = 0.05
    grad_clip: Weight = 1.0
    w_class: Weight = 2.0                # class term of the matching cost and the loss (0219)
    w_l1: Weight = 5.0                   # L1 term (normalised box numbers)
    w_pos: Weight = 1.0                  # within it, the weight of range, azimuth, x, y
    eos_coef: float = Field(0.1, gt=0, le=1)  # weight of the "no object" class in the loss
    # > 0: weight each class's cross-entropy by (most frequent class / its count)^this
    class_balance: float = Field(0.0, ge=0, le=2)
    eval_every: Epochs = 2               # epochs between val losses; the best epoch is kept
    checkpoint_every: Steps = 200        # steps; a killed run resumes from the last one
    seed: Seed = 0
    nproc: Procs = 2                     # > 1: data-parallel under torchrun (gloo on CPU; 0224)

    @model_validator(mode="after")
    def _peaks_need_the_frame(self) -> "DetectConfig":
        if self.proposals == "peaks" and self.local != "input":
            raise ValueError(f"detect.proposals: peaks are found in the radar frame, which the "
                             f"head reads only with detect.local: input (it is {self.local!r}); "
                             f"set detect.local: input or detect.proposals: cells")
        return self


class DetectOutputs(Outputs):
    format: str = "json"
    features: str
    n_memory_cells: list[int]
    best_epoch: int
    steps: int
    trainable_params: int
    metrics: dict[str, float | None]   # val_loss_best: the val figure the epoch was chosen on
    val_losses: list[float] = []
    # per split, the target objects `target_min_z` left out of the set loss (decision 0221)
    targets_below_min_z: dict[str, int] = {}


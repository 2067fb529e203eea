"""`detect_predict` stage: the trained head's detections and captions for the val and test
frames (issue 13, issue 14)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import BatchSize, Outputs, Section


class DetectPredictConfig(Section):
    # Prediction only: changing these re-predicts, it does not retrain the head (`detect`).
    score_threshold: float | None = Field(None, ge=0, le=1)  # None: chosen on val, by:
    # near_f1 = the caption F1 counting only objects written within the near-pair gate of a GT
    # object (a detector's F1 at a centre distance); caption_f1 = the caption F1 (decision 0223)
    threshold_by: Literal["near_f1", "caption_f1"] = "near_f1"
    # N: a class with at least N val caption objects gets its own threshold, by the same
    # criterion from the shared one (decision 0225); null: one threshold for every class
    class_threshold_min_objects: int | None = Field(None, ge=1, le=100_000)
    # Re-decide Sedan vs Bus or Truck by the return's size and strength (`detect`'s classifier,
    # its logit threshold chosen on val by the same criterion; decision 0228)
    truck_by_extent: bool = True
    min_box_score: float = Field(0.01, ge=0, le=1)  # boxes.jsonl keeps detections above it
    # Drop a detection within this BEV distance (m) of a higher-scoring one of its class,
    # before the captions, boxes and AP (duplicates; decision 0194); null: keep them all
    nms_m: float | None = Field(3.0, gt=0, le=100)
    # Then drop a detection whose rotated BEV box overlaps a higher-scoring one's at this IoU or
    # more, of any class (a truck written twice, centres > nms_m apart); null: off
    nms_iou: float | None = Field(None, gt=0, le=1)
    batch_size: BatchSize = 64                       # frames per forward pass


class DetectPredictOutputs(Outputs):
    format: str = "json"
    score_threshold: float
    class_thresholds: dict[str, float] = {}  # K-RADAR class -> its own threshold (0225)
    truck_logit_threshold: float | None = None  # the truck classifier's, None: not used (0228)
    n_frames: dict[str, int]           # split -> frames predicted (masked ones included)
    metrics: dict[str, float | None]   # val figures the threshold was chosen on, align's probes

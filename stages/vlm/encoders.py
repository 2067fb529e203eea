"""The Stage 2 encoders (`finetune.encoder`): which sensor each reads, and which of them Stage 2
trains on raw frames rather than reading cached Stage 1 tokens."""

SENSOR_OF_ENCODER = {"radar": "radar", "radar_scratch": "radar", "radar_tuned": "radar",
                     "camera": "camera", "radar_detections": "radar"}
END_TO_END_RADAR = ("radar_scratch", "radar_tuned")   # fresh / Stage 1 weights, trained here

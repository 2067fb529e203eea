"""Small utilities shared by stages: progress bars, JSON Lines IO, the frame index."""

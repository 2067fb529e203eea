"""Detection: BEV boxes, rotated overlap and average precision (K-RADAR's way of scoring)."""

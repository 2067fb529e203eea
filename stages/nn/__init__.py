"""Torch networks, one readable file each: ResNet-18, the radar and camera encoders, the token
pool, the projector and the Stage 1 alignment head. Importing this package imports torch."""

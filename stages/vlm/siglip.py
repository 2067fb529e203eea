"""SigLIP vision-tower inputs and outputs shared by the stages that run one (`teacher`,
`siglip_prior`): pixel values prepared as `SiglipImageProcessor` does, and patch tokens pooled
to a grid."""
from __future__ import annotations


def preprocess(path: str, image_size: int):
    """Left half of a stereo PNG → SigLIP pixel values (3, S, S) float32 in [-1, 1]."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            w, h = im.size
            left = im.crop((0, 0, w // 2, h))
    except OSError as e:
        raise OSError(f"cannot read camera image {path}: {e}") from e
    return pixel_values(left, image_size)


def pixel_values(image, image_size: int):
    """An RGB PIL image → SigLIP pixel values (3, S, S) float32 in [-1, 1]."""
    import numpy as np
    from PIL import Image

    # Same operations and order as SiglipImageProcessor: resize (bicubic), rescale, normalise.
    image = image.resize((image_size, image_size), Image.Resampling.BICUBIC)
    x = np.asarray(image, np.float32) * (1 / 255)
    x = (x - 0.5) / 0.5
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def pooled_tokens(model, pixel_values, grid: tuple[int, int]):
    """(B, 3, S, S) → patch tokens pooled to `grid`: (B, rows·cols, D), row-major."""
    import torch
    import torch.nn.functional as F

    with torch.no_grad():
        tokens = model(pixel_values=pixel_values).last_hidden_state       # (B, N, D)
    b, n, d = tokens.shape
    side = model.config.image_size // model.config.patch_size
    if side * side != n:
        raise ValueError(f"SigLIP returned {n} tokens, expected {side}×{side} patches")
    fmap = tokens.transpose(1, 2).reshape(b, d, side, side)
    return F.adaptive_avg_pool2d(fmap, grid).flatten(2).transpose(1, 2)

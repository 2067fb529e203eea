"""The small VLM's own vision tower (`model.model.visual`, Qwen2.5-VL's ViT + patch merger) fed
rendered camera scenes: the demo's stand-in for Qwen2.5-VL's image–text pretraining
(`lm_prior` with `vision: true`, decision 0200).

An image becomes exactly as many merged tokens as Stage 2 puts radar tokens in the image slot,
and they go into that slot the same way (`prompts.build_inputs`: `<|image_pad|>` embeddings
overwritten, 1-D text positions), so the LM learns to read *that* slot before it is frozen."""
from __future__ import annotations

MERGE = 2         # Qwen2.5-VL's spatial_merge_size: 2x2 patches -> one LM token
TEMPORAL = 2      # temporal_patch_size: a still image is its own two frames


def grid_side(n_tokens: int) -> int:
    """Merged tokens per side of a square image that gives `n_tokens` LM tokens."""
    side = round(n_tokens ** 0.5)
    if side * side != n_tokens:
        raise ValueError(f"lm_prior.image_tokens={n_tokens}: must be a square (4, 9, 16, ...)")
    return side


def vision_config(hidden_size: int, n_tokens: int, patch_size: int, width: int, depth: int,
                  heads: int) -> dict:
    """A small `vision_config` for `small_config`: the image is `side*MERGE` patches a side, one
    attention window over it (full attention in every block), merged tokens of width H."""
    image = grid_side(n_tokens) * MERGE * patch_size
    return {"depth": depth, "hidden_size": width, "intermediate_size": 2 * width,
            "num_heads": heads, "patch_size": patch_size, "spatial_merge_size": MERGE,
            "temporal_patch_size": TEMPORAL, "window_size": image, "out_hidden_size": hidden_size,
            "fullatt_block_indexes": list(range(depth))}


def image_size(config) -> int:
    """Pixels a side of the images the model's vision tower is configured for (vision_config's
    window covers exactly one image)."""
    return int(config.vision_config.window_size)


def patchify(images, patch_size: int):
    """(B, 3, S, S) pixel values -> Qwen2.5-VL's flattened patches (B*gh*gw, 3*T*P*P) and
    `grid_thw` (B, 3), laid out as `Qwen2VLImageProcessor` does (merge groups contiguous)."""
    import torch

    b, c, s, s2 = images.shape
    g = s // patch_size
    if s != s2 or g * patch_size != s or g % MERGE:
        raise ValueError(f"images of {s}x{s2} px do not tile into {MERGE}x{MERGE} groups of "
                         f"{patch_size}-px patches")
    x = images.unsqueeze(1).expand(b, TEMPORAL, c, s, s)  # (B, T, C, S, S)
    x = x.reshape(b, TEMPORAL, c, g // MERGE, MERGE, patch_size, g // MERGE, MERGE, patch_size)
    x = x.permute(0, 3, 6, 4, 7, 2, 1, 5, 8)  # B, gh/m, gw/m, m, m, C, T, P, P
    flat = x.reshape(b * g * g, c * TEMPORAL * patch_size * patch_size)
    grid = torch.tensor([[1, g, g]] * b, dtype=torch.long)
    return flat, grid


def image_tokens(model, images):
    """(B, 3, S, S) pixel values -> (B, N, H) merged image tokens from `model.model.visual`."""
    visual = model.model.visual
    pixels, grid = patchify(images.to(visual.patch_embed.proj.weight.dtype),
                            int(model.config.vision_config.patch_size))
    merged = visual(pixels, grid_thw=grid).pooler_output
    return merged.reshape(images.shape[0], -1, merged.shape[-1])

"""Qwen2.5-VL configurations: the exact 3B-Instruct one (for parameter accounting on the meta
device) and the small demo one (same class, same layout, tiny sizes)."""
from __future__ import annotations

from typing import Any


def qwen25_vl_3b_dict() -> dict[str, Any]:
    """Qwen/Qwen2.5-VL-3B-Instruct's config.json, written out (no hub access here)."""
    return {
        "architectures": ["Qwen2_5_VLForConditionalGeneration"],
        "attention_dropout": 0.0,
        "bos_token_id": 151643,
        "eos_token_id": 151645,
        "vision_start_token_id": 151652,
        "vision_end_token_id": 151653,
        "vision_token_id": 151654,
        "image_token_id": 151655,
        "video_token_id": 151656,
        "hidden_act": "silu",
        "hidden_size": 2048,
        "initializer_range": 0.02,
        "intermediate_size": 11008,
        "max_position_embeddings": 128000,
        "max_window_layers": 70,
        "model_type": "qwen2_5_vl",
        "num_attention_heads": 16,
        "num_hidden_layers": 36,
        "num_key_value_heads": 2,
        "rms_norm_eps": 1e-06,
        "rope_theta": 1000000.0,
        "sliding_window": 32768,
        "tie_word_embeddings": True,
        "torch_dtype": "bfloat16",
        "use_cache": True,
        "use_sliding_window": False,
        "vision_config": {
            "depth": 32,
            "hidden_act": "silu",
            "hidden_size": 1280,
            "intermediate_size": 3420,
            "num_heads": 16,
            "in_chans": 3,
            "out_hidden_size": 2048,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "spatial_patch_size": 14,
            "window_size": 112,
            "fullatt_block_indexes": [7, 15, 23, 31],
            "tokens_per_second": 2,
            "temporal_patch_size": 2,
        },
        "rope_scaling": {"type": "mrope", "mrope_section": [16, 24, 24]},
        "vocab_size": 151936,
    }


def qwen25_vl_3b_config():
    """The exact Qwen2.5-VL-3B-Instruct `Qwen2_5_VLConfig`."""
    from transformers import Qwen2_5_VLConfig

    return Qwen2_5_VLConfig(**qwen25_vl_3b_dict())


def small_config(vocab_size: int, hidden_size: int = 128, layers: int = 4, heads: int = 4,
                 kv_heads: int = 2, intermediate_size: int | None = None,
                 token_ids: dict[str, int] | None = None, vision: dict | None = None):
    """A tiny `Qwen2_5_VLConfig` for the demo: the 3B layout (GQA, tied embeddings, mrope) at
    small sizes. `vision`: the vision tower's config when `lm_prior` pretrains it on images
    (`stages.vlm.vision.vision_config`); else a minimal one that is never run (text-only)."""
    from transformers import Qwen2_5_VLConfig

    head_dim = hidden_size // heads
    if hidden_size % heads or head_dim % 8:
        raise ValueError(f"vlm.hidden_size={hidden_size} must be a multiple of 8*heads ({8 * heads})")
    # mrope splits head_dim/2 rotary frequencies into (temporal, height, width) as the 3B's
    # [16, 24, 24] splits 64: keep the same 2:3:3 proportions.
    half = head_dim // 2
    t = half // 4
    h = (half - t) // 2
    ids = token_ids or {}
    return Qwen2_5_VLConfig(
        vocab_size=vocab_size,
        hidden_size=hidden_size,
        intermediate_size=intermediate_size or 4 * hidden_size,
        num_hidden_layers=layers,
        num_attention_heads=heads,
        num_key_value_heads=kv_heads,
        max_position_embeddings=1024,
        rms_norm_eps=1e-6,
        rope_theta=10000.0,
        rope_scaling={"type": "mrope", "mrope_section": [t, h, half - t - h]},
        tie_word_embeddings=True,
        use_sliding_window=False,
        bos_token_id=ids.get("bos"),
        eos_token_id=ids.get("eos"),
        pad_token_id=ids.get("pad"),
        image_token_id=ids.get("image", 0),
        video_token_id=ids.get("video", 0),
        vision_start_token_id=ids.get("vision_start", 0),
        vision_end_token_id=ids.get("vision_end", 0),
        vision_config=vision or {"depth": 1, "hidden_size": 16, "intermediate_size": 16,
                                 "num_heads": 1, "out_hidden_size": hidden_size,
                                 "fullatt_block_indexes": [0]},
    )

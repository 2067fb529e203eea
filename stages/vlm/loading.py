"""Loading the frozen VLM and its tokenizer from local directories, offline."""
from __future__ import annotations

from pathlib import Path

DTYPES = ("float32", "bfloat16", "float16")


def torch_dtype(name: str):
    import torch

    if name not in DTYPES:
        raise ValueError(f"vlm.dtype={name!r}: expected one of {DTYPES}")
    return getattr(torch, name)


def vlm_dirs(vlm_cfg, inputs) -> tuple[Path, Path]:
    """(model dir, tokenizer dir): `vlm.path` (paper: a local Qwen2.5-VL-3B-Instruct checkout)
    or the `lm_prior` artifact (demo)."""
    if vlm_cfg.path is not None:
        path = Path(vlm_cfg.path).expanduser()
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"vlm.path={vlm_cfg.path!r}: no config.json there "
                                    "(expected a local Qwen2.5-VL model directory)")
        return path, path
    if "lm_prior" not in inputs:
        raise ValueError("vlm.path is null and no lm_prior artifact was given: enable lm_prior "
                         "or set vlm.path to a local Qwen2.5-VL directory")
    art = inputs["lm_prior"]
    return art.file("model"), art.file("tokenizer")


def load_vlm(model_dir: Path, tokenizer_dir: Path | None = None, dtype: str = "float32",
             hidden_size: int | None = None, attention: str = "sdpa"):
    """Load `Qwen2_5_VLForConditionalGeneration` + tokenizer offline, frozen and in eval mode.

    `hidden_size` (the `vlm.hidden_size` key) is checked against the checkpoint, since the
    projector's output width is built from it. `attention` is the attention kernel
    (`stages.training.precision.attention`: eager for bf16 on a CPU)."""
    from transformers import AutoTokenizer, Qwen2_5_VLForConditionalGeneration

    model = Qwen2_5_VLForConditionalGeneration.from_pretrained(
        str(model_dir), local_files_only=True, dtype=torch_dtype(dtype),
        attn_implementation=attention)
    actual = model.config.text_config.hidden_size
    if hidden_size is not None and actual != hidden_size:
        raise ValueError(f"vlm.hidden_size={hidden_size} but {model_dir}/config.json has text "
                         f"hidden_size {actual}")
    tokenizer = AutoTokenizer.from_pretrained(str(tokenizer_dir or model_dir),
                                              local_files_only=True)
    tokenizer.padding_side = "left"
    model.requires_grad_(False)
    model.eval()
    return model, tokenizer

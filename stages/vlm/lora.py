"""LoRA placement for Stage 2: rank r on projections of the *language* layers only (the
paper's q_proj/k_proj by default)."""
from __future__ import annotations

# peft full-matches a string target against module names. Anchoring on `language_model.layers`
# keeps the vision tower out even if a future release names its projections q_proj/k_proj.
# qk = the paper's placement: LoRA can change where the LM attends, not what a value carries;
# attention adds v and o; all adds the MLP (`finetune.lora_modules`).
TARGETS = {"qk": r"self_attn\.(q_proj|k_proj)",
           "attention": r"self_attn\.(q_proj|k_proj|v_proj|o_proj)",
           "all": r"(self_attn\.(q_proj|k_proj|v_proj|o_proj)|mlp\.(gate_proj|up_proj|down_proj))"}


def target_modules(modules: str = "qk") -> str:
    """The peft target regex of a `finetune.lora_modules` value."""
    if modules not in TARGETS:
        raise ValueError(f"lora modules must be one of {', '.join(TARGETS)}, not {modules!r}")
    return r".*language_model\.layers\.\d+\." + TARGETS[modules]


def lora_config(r: int = 16, alpha: int | None = None, dropout: float = 0.0,
                modules: str = "qk"):
    """peft LoraConfig for Stage 2. alpha defaults to 2r (the paper gives r only)."""
    from peft import LoraConfig

    return LoraConfig(r=r, lora_alpha=alpha or 2 * r, lora_dropout=dropout, bias="none",
                      target_modules=target_modules(modules))


def add_lora(model, r: int = 16, alpha: int | None = None, dropout: float = 0.0,
             modules: str = "qk"):
    """Wrap a frozen VLM in a peft model; only the LoRA matrices are trainable."""
    from peft import get_peft_model

    for p in model.parameters():
        p.requires_grad_(False)
    return get_peft_model(model, lora_config(r, alpha, dropout, modules))


def trainable_parameters(model) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def load_adapter(model, adapter_dir: str):
    """Attach a saved adapter to a frozen VLM, refusing a checkpoint that lacks any LoRA key.

    peft only warns about missing keys; a silently half-initialised adapter would decode
    with random LoRA B=0 layers and look like a model that ignores radar."""
    from peft import PeftModel

    for p in model.parameters():
        p.requires_grad_(False)
    peft_model = PeftModel.from_pretrained(model, adapter_dir, is_trainable=False)
    expected = _lora_keys(peft_model)
    from safetensors import safe_open

    path = f"{adapter_dir}/adapter_model.safetensors"
    with safe_open(path, framework="pt") as f:
        stored = {_normalise(k) for k in f.keys()}
    missing = sorted(k for k in expected if k not in stored)
    if missing:
        raise ValueError(f"{path}: adapter is missing {len(missing)} LoRA keys, e.g. {missing[0]}")
    return peft_model


def _lora_keys(peft_model) -> set[str]:
    return {_normalise(n) for n, _ in peft_model.named_parameters() if "lora_" in n}


def _normalise(key: str) -> str:
    # peft stores keys without the adapter name ("lora_A.weight"); live names carry it
    # ("lora_A.default.weight") and a "base_model.model." prefix.
    key = key.replace(".default", "")
    return key.removeprefix("base_model.model.")

"""Training infrastructure shared by `align` and `finetune`: streaming Zarr data sets,
safetensors checkpoints (never pickle), data-parallel helpers and seeding."""

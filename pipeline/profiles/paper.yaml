# The paper profile: real K-RADAR, full geometry, real checkpoints from local paths (offline),
# GPU. Same stages and code as the demo; only the config differs. Edit the paths.
profile: paper

vlm:
  path: /models/Qwen2.5-VL-3B-Instruct
  hidden_size: 2048
  dtype: bfloat16

ingest:
  source: kradar
  roots: [/data/kradar]   # placeholder: your K-RADAR root folder(s)
  split:
    train: [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
    val: [5, 7, 23]
    test: [18, 38, 42, 46]

project:
  channels: 5
  scheduler: threads

captions:
  format: json
  top_k: 4

teacher:
  model_path: /models/siglip-base-patch16-224

align:
  pool: avg
  output_norm: layernorm

finetune:
  encoder: radar
  lora_r: 16

score:
  predictions: null

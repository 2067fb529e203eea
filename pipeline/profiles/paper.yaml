# The paper profile: real K-RADAR, full geometry, real checkpoints from local paths (offline),
# a GPU. Same stages and code as the demo; only the config differs. Edit the paths, or pass
# them with -s (e.g. -s 'ingest.roots=[/data/kradar]'). Keys not written here take the schema
# defaults (see pipeline/profiles/demo.yaml for every key).
profile: paper

vlm:
  path: /models/Qwen2.5-VL-3B-Instruct   # a local Qwen2.5-VL-3B-Instruct directory
  hidden_size: 2048
  dtype: bfloat16                        # frozen, loaded in bf16 (the paper: fp16)

ingest:
  source: kradar
  roots: [/data/kradar]   # your K-RADAR root folder(s), sequence folders 1 ... 58 below them
  split:                  # the paper's Table II
    train: [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
    val: [5, 7, 23]
    test: [18, 38, 42, 46]
  heldout_weathers: [fog, lightsnow]  # the paper's: never in train or val (ingest checks)
  on_bad_frame: quarantine  # some tesseracts of sequences 7 and 8 are corrupt (K-Radar #76)

project:
  channels: 5             # 66 for the paper's 66ch column
  scheduler: processes    # or tcp://scheduler:8786 for a dask.distributed cluster
  workers: 8              # inflate-bound: one worker per core; ~0.8 GB RSS each (isal: 0.1 GB)
  inflater: libdeflate
  on_bad_frame: nan       # a corrupt tesseract becomes an all-NaN frame listed in the manifest
  elevation_maps: false   # the demo's default (0253) is not yet checked on real K-RADAR frames

captions:
  format: json
  top_k: 4
  json_count: false       # the paper's JSON shape {"objects": [...]} (the demo adds "count", 0041)

teacher:
  model_path: /models/siglip-base-patch16-224   # a local google/siglip-base-patch16-224
  grid: [4, 4]            # [8, 4] with align.pool: xattn (32 queries)
  batch_size: 64

align:
  pool: avg
  output_norm: layernorm
  epochs: 30
  batch_size: 32
  lr: 0.001
  workers: 4

detect:
  enabled: false  # the paper has no head; true trains it on the full-geometry features
  local: layer1   # stride 4 (64 x 27 cells, 1.85 m x 4 deg as the demo's stem map); conv1's
                  # 128 x 54 x 64 map would be 1.7 MB a frame in the frozen cache (decision 0193),
                  # `input` and window 7 (the demo default, decision 0194) are unmeasured here
  window: 3
  proposals: cells  # peaks are found in the radar frame (local: input), unmeasured here
  target_min_z: null  # train on every object: the visibility gate is unmeasured here
  n_queries: 24       # the demo's 48 (decision 0224) is unmeasured here
  nproc: 1

finetune:
  encoder: radar        # the paper's Stage 2: the frozen Stage-1 tokens, LoRA on q/k
  lora_modules: qk
  lora_r: 16
  epochs: 3
  batch_size: 8
  lr: 0.0002
  gradient_checkpointing: true
  camera_size: [224, 448]

decode:
  max_new_tokens: 128
  batch_size: 32

score:
  predictions: null

# The demo profile (the embedded default of `pipeline run`): the simulator writes the paper's
# 19 sequences at a reduced geometry and every stage runs on 2 CPU cores with small models.
# Every key is written out with its default so you can see what there is to change.
profile: demo

vlm:                      # the frozen language model (shared by lm_prior/align/finetune/decode)
  path: null              # null: the small LM trained by lm_prior
  hidden_size: 128
  dtype: float32

simulate:
  geometry: demo          # full | demo | test
  frames_per_sequence: 40
  sequences: null         # null: the paper's 19 sequences (Table II)
  seed: 0

ingest:
  source: sim             # sim (the simulate stage's tree) | kradar (ingest.roots)
  roots: []
  split:                  # the paper's Table II
    train: [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
    val: [5, 7, 23]
    test: [18, 38, 42, 46]
  on_bad_frame: quarantine

project:
  channels: 5             # 5 | 66
  scheduler: threads      # threads | processes | tcp://host:8786
  workers: 2

captions:
  format: json            # prose | json
  top_k: 4
  max_range_m: 80.0
  max_abs_azimuth_deg: 53.0

teacher:
  model_path: null        # null: a small SigLIP built from a config
  grid: [4, 4]
  batch_size: 16

align:
  pool: avg               # avg | xattn
  output_norm: layernorm  # layernorm | none
  epochs: 4
  batch_size: 16
  lr: 0.001
  seed: 0
  nproc: 1

lm_prior:
  enabled: true
  steps: 300
  seed: 0

finetune:
  encoder: radar          # radar | camera
  lora_r: 16
  epochs: 3
  batch_size: 16
  lr: 0.0002
  seed: 0
  nproc: 1

decode:
  max_new_tokens: 96
  batch_size: 32
  swap_test: true

score:
  predictions: null       # a predictions JSONL to score instead of decode's output
  bootstrap: 1000
  seed: 0

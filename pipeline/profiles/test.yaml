# The test profile: the whole pipeline in about a minute on 2 CPU cores, for the end-to-end test
# and a smoke run (`pipeline run -c test`). Tiny geometry, five sequences, a few steps per stage:
# it proves the plumbing, not the method (use `demo` for results that mean something).
profile: test

simulate:
  geometry: test
  frames_per_sequence: 6
  sequences: [1, 2, 5, 18, 38]
  workers: 1

ingest:
  split:
    train: [1, 2]
    val: [5]
    test: [18, 38]

project:
  workers: 1

lm_prior:
  steps: 20
  vision: true            # exercise the VLM pretraining end to end
  batch_size: 16
  corpus_size: 32
  holdout: 8
  patch_size: 4
  vision_width: 32
  workers: 1

siglip_prior:
  corpus_size: 64
  holdout: 16
  epochs: 1
  batch_size: 16
  workers: 1
  vision: {image_size: 32}

align:
  epochs: 1
  batch_size: 4

detect:
  enabled: true
  epochs: 2
  batch_size: 4
  d_model: 32
  ffn: 64
  layers: 1
  n_queries: 8
  eval_every: 1
  nproc: 1

finetune:
  epochs: 1
  batch_size: 4

decode:
  max_new_tokens: 40

score:
  bootstrap: 20

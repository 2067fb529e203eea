# The demo profile (the embedded default of `pipeline run`): the simulator writes the paper's
# 19 sequences at a reduced geometry and every stage runs on 2 CPU cores with small models of
# the same classes as the paper's. Every key is written out with its default so you can see
# what there is to change (a test keeps this file equal to the schema defaults).
profile: demo

vlm:                      # the frozen language model (shared by lm_prior/align/finetune/decode)
  path: null              # null: the small Qwen2.5-VL-class LM trained by lm_prior
  hidden_size: 128        # H: projector output = the LM's hidden size (2048 for Qwen2.5-VL-3B)
  dtype: float32

simulate:
  geometry: demo          # full (64, 256, 37, 107) | demo (16, 64, 8, 27) | test
  frames_per_sequence: 40
  frame_stride: 5         # keep every 5th 10 Hz frame: 40 frames span a 20 s drive
  extra_frames_per_sequence: null  # frames of each extra train sequence (null: as above)
  sequences: null         # null: the paper's 19 (Table II) + 48 seeded (46 train, 2 val), 6 val, 8 test extras
  scenes: {}              # extra sequences re-driving a route: {id: {route, weather, severity}}
  seed: 0
  label_version: v1.0     # v1.0 | v1.0-short | v1.1 | v2.0 | v2.0-oneline | v2.1
  workers: 2              # processes (one sequence each); the files do not depend on it

ingest:
  source: sim             # sim (the simulate stage's tree) | kradar (ingest.roots)
  roots: []               # K-RADAR root folders (source: kradar)
  geometry: null          # null: from the simulator, or full for kradar
  dz_m: 0.7               # radar height above the LiDAR frame (not in the calibration file)
  split:                  # the paper's Table II + the demo's extras: 101-148 train (decision 0068)
                          # but 118 and 130 (heavy snow: val, decision 0222), 301-306 val,
                          # 201-208 test (3 sequences per test weather; decision 0110)
    train: [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47, 101, 102, 103, 104, 105, 106, 107, 108, 109,
            110, 111, 112, 113, 114, 115, 116, 117, 119, 120, 121, 122, 123, 124, 125, 126,
            127, 128, 129, 131, 132, 133, 134, 135, 136, 137, 138, 139, 140, 141, 142, 143,
            144, 145, 146, 147, 148]
    val: [5, 7, 23, 301, 302, 303, 304, 305, 306, 118, 130]
    test: [18, 38, 42, 46, 201, 202, 203, 204, 205, 206, 207, 208]
  heldout_weathers: [fog, lightsnow]  # a train/val sequence with one of these fails ingest
  on_bad_frame: quarantine  # quarantine | fail

project:
  channels: 5             # 5 | 66 (66 = every Doppler bin + range + azimuth)
  scheduler: threads      # threads | processes | tcp://host:8786 (dask.distributed)
  workers: 2
  inflater: libdeflate    # libdeflate | isal
  on_bad_frame: fail      # fail | nan
  elevation_maps: true    # also how far up each bin's return reaches, for the truck classifier (0253; libdeflate)

captions:
  format: json            # prose | json
  top_k: 4
  max_range_m: 80.0
  max_abs_azimuth_deg: 53.0
  json_count: true        # JSON captions lead with "count" (false: the paper's exact shape)
  prose:
    none: There are no objects.
    one: 'There is 1 object: {objects}.'
    many: 'There are {count} objects. Closest: {objects}.'
    object: '{article} {cls} {bearing} at {range} m'
    separator: ', '

siglip_prior:             # demo stand-in for SigLIP's web pretraining (teacher.model_path null):
  enabled: true           #   the vision tower learns caption content on random rendered scenes
  corpus_size: 4000       # scenes rendered for pretraining; none is a dataset frame
  holdout: 400
  epochs: 3
  batch_size: 64
  precision: float32      # float32 | bfloat16 | auto (bf16 where the CPU has it; decision 0201)
  lr: 0.002
  weight_decay: 0.05
  invariance: 0.1         # pull a scene's tokens under two looks together (0: one view)
  seed: 0
  workers: 2
  fov_max_range_m: 80.0
  fov_max_abs_azimuth_deg: 53.0
  vision: {image_size: 128, patch_size: 8, hidden_size: 64, intermediate_size: 128,
           num_hidden_layers: 2, num_attention_heads: 2}

teacher:
  model_path: null        # null: the vision tower trained by siglip_prior
  grid: [4, 4]            # teacher tokens pooled to the radar token grid ([8, 4] for x-attn)
  batch_size: 16
  splits: [train, val]
  seed: 0                 # initialises a random tower when siglip_prior is disabled
  demo: {image_size: 128, patch_size: 8, hidden_size: 64, intermediate_size: 128,
         num_hidden_layers: 2, num_attention_heads: 2}

align:
  pool: avg               # avg | xattn
  output_norm: layernorm  # layernorm | none (the paper's failure mode)
  output_stride: auto     # auto: 32 (ResNet-18) where layer4 has the token grid's cells, else
                          # 16 | 8 (dilated layer3/4): 8 here, an 8×4 map (decisions 0069, 0201)
  precision: auto         # bf16 on a CPU with AMX/AVX512-BF16 or a bf16 GPU, else fp32 (decision 0201)
  epochs: 2
  batch_size: 16
  lr: 0.001
  weight_decay: 0.01
  warmup_frac: 0.05
  seed: 0
  nproc: 1                # > 1: torchrun / DDP (gloo on CPU, NCCL on GPU)
  workers: 0              # data-loader worker processes
  checkpoint_every: 50    # steps; a killed run resumes from the last checkpoint
  position_weight: 0.0    # > 0: a per-token position loss beside the alignment (0230)
  fov_max_range_m: 80.0
  fov_max_abs_azimuth_deg: 53.0

detect:                   # the set-prediction head on the Stage-1 encoder (docs/detection.md)
  enabled: true           # train it and score it beside the captions; the demo's Stage 2 reads it (0190, 0233)
  features: pyramid       # map (layer4 cells) | tokens (pooled radar tokens) | pyramid (layer2-4) | fine (layer1-4)
  local: input            # none | stem | layer1 | input: the finer map the box read-out samples (decisions 0193, 0194)
  window: 7               # cells per side of the patch sampled around each reference (decision 0194)
  proposals: peaks        # cells | peaks: queries start on the frame's strongest power peaks per range row (decision 0219)
  dense_loss: false       # with peaks: also train the cells' dense read-out
  peak_score: true        # with peaks: the query embeds its peak's row z-score
  peak_floor: train       # train | frame | both: a row's level: the train mean, the frame's row median, or both (0220)
  target_min_z: 2.0       # train on the objects whose bins reach this row z-score; null: all (0221)
  finetune_encoder: false # true: train the encoder too, at encoder_lr
  encoder_lr: 0.0001
  d_model: 128
  n_queries: 48           # the strongest 48 peaks: 24 left 30 % of the missed objects unproposed (0224)
  layers: 2               # decision 0193
  heads: 4
  ffn: 256
  dropout: 0.0
  epochs: 8               # 8 x 37 steps of 64: the stage's 2-minute budget (decisions 0192, 0193)
  batch_size: 64
  lr: 0.001
  weight_decay: 0.0001
  warmup_frac: 0.05
  grad_clip: 1.0
  w_class: 2.0            # decision 0219
  w_l1: 5.0
  w_pos: 1.0              # weight of range, azimuth, x, y within the L1 term
  eos_coef: 0.1
  class_balance: 0.0       # > 0: class cross-entropy weight (most frequent class / count)^this (0219)
  eval_every: 2           # epochs between val losses; the best epoch's weights are kept
  checkpoint_every: 200
  seed: 0
  nproc: 2                # two processes, one per core: 48 queries within the 2 minutes (0224)

detect_predict:           # the trained head on the val and test frames (a test edit reruns only this)
  score_threshold: null   # null: the confidence with the best val `threshold_by`
  threshold_by: near_f1   # near_f1: objects count only where they are (0223); caption_f1
  class_threshold_min_objects: null  # N: a class with >= N val caption objects gets its own threshold (0225)
  truck_by_extent: true   # re-decide Sedan vs Bus or Truck by the return's size and strength (0228)
  min_box_score: 0.01
  nms_m: 3.0              # drop same-class detections this close (m) to a higher-scoring one; null: off (0194)
  nms_iou: null           # then drop a detection whose BEV box overlaps a higher-scoring one's at this IoU, any class
  batch_size: 64

lm_prior:
  enabled: true
  steps: 250
  seed: 0
  vocab_size: 512
  layers: 4
  heads: 4
  kv_heads: 2
  batch_size: 32
  lr: 0.002
  precision: auto         # bf16 + eager attention where the CPU has bf16: 1.7-2.1x as fast (0239)
  vision: true            # pretrain as a VLM, own vision tower on rendered scenes (0200, 0213)
  vision_tower: own       # own = its ViT from scratch; siglip = siglip_prior's tower, frozen (0218)
  corpus_size: 2000       # rendered random scenes with captions (none a dataset frame)
  holdout: 64             # of them, held out: caption loss with true vs shuffled images
  text_fraction: 0.5      # share of each batch that is text-only train captions (empty slot)
  image_tokens: 16        # merged tokens per image, as many as Stage 2's radar tokens
  patch_size: 16          # pixels; image side = sqrt(image_tokens) * 2 * patch_size = 128
  vision_layers: 2
  vision_width: 64
  vision_heads: 2
  workers: 2              # rendering processes; the corpus does not depend on it

finetune:
  encoder: radar_detections  # the detect head's set predictions, a token per query (0233) | radar (the paper's:
                          # the frozen Stage-1 tokens) | camera (baseline: unfrozen ResNet-18, no Stage 1) | radar_scratch | radar_tuned (0215)
  detection_tokens: 16    # radar_detections: tokens, one per detection, nearest first
  head_tokens: written    # written: what detect_predict's rule writes (0236) | confident: the most object-like
                          # queries (0233) | both: the written, then the others
  detection_digits: null  # null: the encoder's own (radar_detections: true, else false): the tokens also spell range and azimuth in digits (0241, 0242)
  gt_statements: null     # null: the encoder's own (radar_detections: 0.75, else 0): share of train frames (per epoch) reading their GT objects as tokens (0242, 0244)
  lora_r: 16
  lora_alpha: null        # null: 2 * lora_r
  lora_dropout: 0.0
  lora_modules: null      # null: the encoder's own (radar_detections: all; else qk) | qk: the paper's q_proj, k_proj; attention: + v, o; all: + the MLP (0227)
  precision: null         # null: the encoder's own: auto (bf16 + eager attention where the CPU has bf16: 1.5x per epoch, 0238)
                          # for radar_detections, radar; float32 for camera, radar_scratch, radar_tuned (0240)
  encoder_precision: float32  # the camera / radar_scratch encoder: bf16 saves 39 % there, val loss +0.007 (0202)
  epochs: null            # null: the encoder's own: radar_detections 12 (0233), else 4 (chosen on the val caption loss, 0213)
  class_weight: null      # null: the encoder's own: radar_detections 3, else 1: the loss weight of class-word tokens (0237)
  batch_size: 16
  lr: 0.002
  projector_lr: null      # null: same as lr
  warmup_frac: 0.05
  grad_clip: 1.0
  gradient_checkpointing: false
  checkpoint_steps: 50
  length_group: 0         # > 0: batches of similar caption length (decision 0070)
  camera_size: [96, 192]  # camera baseline input (height, width)
  seed: 0
  nproc: 1

decode:
  max_new_tokens: 96
  batch_size: 128         # one greedy loop for 128 captions: 1.5x the captions/s of 32 (decision 0234)
  swap_test: true         # decode again with the radar input replaced by zeros and by noise
  seed: 0
  precision: auto         # the LM's precision in finetune, where the CPU has bf16: 1.18x the captions/s (0238, 0240)
  splits: [val, test]     # captioned; both, so -s score.split=val reruns only score

score:
  predictions: null       # a predictions JSONL to score instead of decode's output
  format: null            # null: the captions stage's format
  split: test             # val | test: val decides (every choice), test reports
  bootstrap: 4000         # replicates: a 2.5 % bound to within ±0.5 % of the draws (0248)
  ci_level: 0.95
  seed: 0
  qualitative_per_weather: 2

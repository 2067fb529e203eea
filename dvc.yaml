# Generated from pipeline/registry.py by `pipeline dag --dvc --write`; do not edit.
stages:
  simulate:
    cmd: pipeline run --only simulate -c params.yaml
    params:
    - params.yaml:
      - simulate
    deps:
    - schemas/__init__.py
    - schemas/base.py
    - schemas/ingest.py
    - schemas/simulate.py
    - stages/__init__.py
    - stages/common/__init__.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/camera.py
    - stages/kradar/errors.py
    - stages/kradar/geometry.py
    - stages/kradar/labels.py
    - stages/kradar/matfile.py
    - stages/kradar/reader.py
    - stages/kradar/scene.py
    - stages/kradar/simulator.py
    - stages/kradar/weather.py
    - stages/simulate.py
    outs:
    - .pipeline/refs/simulate.json:
        cache: false
        persist: true
  ingest:
    cmd: pipeline run --only ingest -c params.yaml
    params:
    - params.yaml:
      - ingest
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/ingest.py
    - stages/__init__.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/heldout.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/ingest.py
    - stages/kradar/__init__.py
    - stages/kradar/errors.py
    - stages/kradar/geometry.py
    - stages/kradar/index_check.py
    - stages/kradar/labels.py
    - stages/kradar/matfile.py
    - stages/kradar/reader.py
    - .pipeline/refs/simulate.json
    outs:
    - .pipeline/refs/ingest.json:
        cache: false
        persist: true
  project:
    cmd: pipeline run --only project -c params.yaml
    params:
    - params.yaml:
      - project
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/project.py
    - stages/__init__.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/elevation.py
    - stages/kradar/errors.py
    - stages/kradar/fingerprint.py
    - stages/kradar/geometry.py
    - stages/kradar/matfile.py
    - stages/kradar/projection.py
    - stages/kradar/zarr_io.py
    - stages/project.py
    - .pipeline/refs/ingest.json
    outs:
    - .pipeline/refs/project.json:
        cache: false
        persist: true
  captions:
    cmd: pipeline run --only captions -c params.yaml
    params:
    - params.yaml:
      - captions
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/captions.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - .pipeline/refs/ingest.json
    outs:
    - .pipeline/refs/captions.json:
        cache: false
        persist: true
  siglip_prior:
    cmd: pipeline run --only siglip_prior -c params.yaml
    params:
    - params.yaml:
      - siglip_prior
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/siglip_prior.py
    - schemas/teacher.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/camera.py
    - stages/kradar/camera_corpus.py
    - stages/kradar/geometry.py
    - stages/kradar/scene.py
    - stages/kradar/weather.py
    - stages/siglip_prior.py
    - stages/training/__init__.py
    - stages/training/ddp.py
    - stages/training/optim.py
    - stages/training/precision.py
    - stages/training/schedule.py
    - stages/vlm/__init__.py
    - stages/vlm/siglip.py
    - .pipeline/refs/ingest.json
    outs:
    - .pipeline/refs/siglip_prior.json:
        cache: false
        persist: true
  lm_prior:
    cmd: pipeline run --only lm_prior -c params.yaml
    params:
    - params.yaml:
      - lm_prior
      - vlm
      - captions
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - schemas/lm_prior.py
    - schemas/vlm.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/camera.py
    - stages/kradar/camera_corpus.py
    - stages/kradar/geometry.py
    - stages/kradar/scene.py
    - stages/kradar/weather.py
    - stages/lm_prior.py
    - stages/training/__init__.py
    - stages/training/ddp.py
    - stages/training/optim.py
    - stages/training/precision.py
    - stages/training/schedule.py
    - stages/vlm/__init__.py
    - stages/vlm/configs.py
    - stages/vlm/data.py
    - stages/vlm/prompts.py
    - stages/vlm/siglip.py
    - stages/vlm/tokenizer.py
    - stages/vlm/vision.py
    - .pipeline/refs/captions.json
    - .pipeline/refs/ingest.json
    outs:
    - .pipeline/refs/lm_prior.json:
        cache: false
        persist: true
  teacher:
    cmd: pipeline run --only teacher -c params.yaml
    params:
    - params.yaml:
      - teacher
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/teacher.py
    - stages/__init__.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/fingerprint.py
    - stages/teacher.py
    - stages/vlm/__init__.py
    - stages/vlm/siglip.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/siglip_prior.json
    outs:
    - .pipeline/refs/teacher.json:
        cache: false
        persist: true
  align:
    cmd: pipeline run --only align -c params.yaml
    params:
    - params.yaml:
      - align
      - vlm
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/align.py
    - schemas/base.py
    - schemas/vlm.py
    - stages/__init__.py
    - stages/align.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/kradar/__init__.py
    - stages/kradar/zarr_io.py
    - stages/nn/__init__.py
    - stages/nn/align_head.py
    - stages/nn/pooling.py
    - stages/nn/projector.py
    - stages/nn/radar_encoder.py
    - stages/nn/resnet.py
    - stages/training/__init__.py
    - stages/training/checkpoint.py
    - stages/training/data.py
    - stages/training/ddp.py
    - stages/training/job.py
    - stages/training/optim.py
    - stages/training/positions.py
    - stages/training/precision.py
    - stages/training/probes.py
    - stages/training/schedule.py
    - stages/training/seed.py
    - stages/vlm/__init__.py
    - stages/vlm/features.py
    - stages/vlm/sensors.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/teacher.json
    outs:
    - .pipeline/refs/align.json:
        cache: false
        persist: true
  detect:
    cmd: pipeline run --only detect -c params.yaml
    params:
    - params.yaml:
      - detect
      - captions
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - schemas/detect.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/detect.py
    - stages/detection/__init__.py
    - stages/detection/extent.py
    - stages/detection/head.py
    - stages/detection/metrics.py
    - stages/kradar/__init__.py
    - stages/kradar/elevation.py
    - stages/kradar/zarr_io.py
    - stages/nn/__init__.py
    - stages/nn/align_head.py
    - stages/nn/detr_head.py
    - stages/nn/pooling.py
    - stages/nn/projector.py
    - stages/nn/radar_encoder.py
    - stages/nn/resnet.py
    - stages/training/__init__.py
    - stages/training/checkpoint.py
    - stages/training/data.py
    - stages/training/ddp.py
    - stages/training/job.py
    - stages/training/optim.py
    - stages/training/schedule.py
    - stages/training/seed.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/align.json
    outs:
    - .pipeline/refs/detect.json:
        cache: false
        persist: true
  detect_predict:
    cmd: pipeline run --only detect_predict -c params.yaml
    params:
    - params.yaml:
      - detect_predict
      - captions
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - schemas/detect.py
    - schemas/detect_predict.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/metrics.py
    - stages/captioning/numbers.py
    - stages/captioning/parse.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/detect_predict.py
    - stages/detection/__init__.py
    - stages/detection/extent.py
    - stages/detection/head.py
    - stages/detection/metrics.py
    - stages/detection/rule.py
    - stages/detection/tokens.py
    - stages/kradar/__init__.py
    - stages/kradar/elevation.py
    - stages/kradar/zarr_io.py
    - stages/nn/__init__.py
    - stages/nn/align_head.py
    - stages/nn/detr_head.py
    - stages/nn/pooling.py
    - stages/nn/projector.py
    - stages/nn/radar_encoder.py
    - stages/nn/resnet.py
    - stages/training/__init__.py
    - stages/training/checkpoint.py
    - stages/training/data.py
    - stages/training/precision.py
    - stages/vlm/__init__.py
    - stages/vlm/features.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/align.json
    - .pipeline/refs/detect.json
    outs:
    - .pipeline/refs/detect_predict.json:
        cache: false
        persist: true
  finetune:
    cmd: pipeline run --only finetune -c params.yaml
    params:
    - params.yaml:
      - finetune
      - vlm
      - captions
      - detect_predict
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - schemas/detect.py
    - schemas/detect_predict.py
    - schemas/finetune.py
    - schemas/vlm.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/metrics.py
    - stages/captioning/numbers.py
    - stages/captioning/parse.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/detection/__init__.py
    - stages/detection/extent.py
    - stages/detection/head.py
    - stages/detection/metrics.py
    - stages/detection/rule.py
    - stages/detection/tokens.py
    - stages/finetune.py
    - stages/kradar/__init__.py
    - stages/kradar/elevation.py
    - stages/kradar/zarr_io.py
    - stages/nn/__init__.py
    - stages/nn/align_head.py
    - stages/nn/camera_encoder.py
    - stages/nn/detr_head.py
    - stages/nn/pooling.py
    - stages/nn/projector.py
    - stages/nn/radar_encoder.py
    - stages/nn/resnet.py
    - stages/training/__init__.py
    - stages/training/checkpoint.py
    - stages/training/data.py
    - stages/training/ddp.py
    - stages/training/optim.py
    - stages/training/precision.py
    - stages/training/schedule.py
    - stages/training/seed.py
    - stages/vlm/__init__.py
    - stages/vlm/captioner.py
    - stages/vlm/checkpoint.py
    - stages/vlm/data.py
    - stages/vlm/encoders.py
    - stages/vlm/features.py
    - stages/vlm/generate.py
    - stages/vlm/loading.py
    - stages/vlm/lora.py
    - stages/vlm/prompts.py
    - stages/vlm/sensors.py
    - stages/vlm/tokenizer.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/captions.json
    - .pipeline/refs/align.json
    - .pipeline/refs/lm_prior.json
    - .pipeline/refs/detect.json
    outs:
    - .pipeline/refs/finetune.json:
        cache: false
        persist: true
  decode:
    cmd: pipeline run --only decode -c params.yaml
    params:
    - params.yaml:
      - decode
      - vlm
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/captions.py
    - schemas/decode.py
    - schemas/detect.py
    - schemas/vlm.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/metrics.py
    - stages/captioning/numbers.py
    - stages/captioning/parse.py
    - stages/captioning/render.py
    - stages/captioning/sectors.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/common/progress.py
    - stages/decode.py
    - stages/detection/__init__.py
    - stages/detection/extent.py
    - stages/detection/head.py
    - stages/detection/metrics.py
    - stages/detection/rule.py
    - stages/detection/tokens.py
    - stages/kradar/__init__.py
    - stages/kradar/elevation.py
    - stages/kradar/zarr_io.py
    - stages/nn/__init__.py
    - stages/nn/align_head.py
    - stages/nn/camera_encoder.py
    - stages/nn/detr_head.py
    - stages/nn/pooling.py
    - stages/nn/projector.py
    - stages/nn/radar_encoder.py
    - stages/nn/resnet.py
    - stages/training/__init__.py
    - stages/training/checkpoint.py
    - stages/training/data.py
    - stages/training/precision.py
    - stages/vlm/__init__.py
    - stages/vlm/captioner.py
    - stages/vlm/data.py
    - stages/vlm/encoders.py
    - stages/vlm/features.py
    - stages/vlm/generate.py
    - stages/vlm/loading.py
    - stages/vlm/lora.py
    - stages/vlm/prompts.py
    - stages/vlm/sensors.py
    - stages/vlm/tokenizer.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/captions.json
    - .pipeline/refs/align.json
    - .pipeline/refs/finetune.json
    - .pipeline/refs/lm_prior.json
    - .pipeline/refs/detect.json
    outs:
    - .pipeline/refs/decode.json:
        cache: false
        persist: true
  score:
    cmd: pipeline run --only score -c params.yaml
    params:
    - params.yaml:
      - score
    deps:
    - artifacts/__init__.py
    - artifacts/view.py
    - schemas/__init__.py
    - schemas/base.py
    - schemas/score.py
    - stages/__init__.py
    - stages/captioning/__init__.py
    - stages/captioning/bootstrap.py
    - stages/captioning/figures.py
    - stages/captioning/heatmap.py
    - stages/captioning/metrics.py
    - stages/captioning/numbers.py
    - stages/captioning/parse.py
    - stages/captioning/render.py
    - stages/captioning/report.py
    - stages/captioning/sectors.py
    - stages/captioning/table1.py
    - stages/captioning/vocab.py
    - stages/common/__init__.py
    - stages/common/frames.py
    - stages/common/inputs.py
    - stages/common/jsonl.py
    - stages/detection/__init__.py
    - stages/detection/metrics.py
    - stages/detection/scoring.py
    - stages/kradar/__init__.py
    - stages/kradar/zarr_io.py
    - stages/score.py
    - .pipeline/refs/ingest.json
    - .pipeline/refs/project.json
    - .pipeline/refs/captions.json
    - .pipeline/refs/decode.json
    - .pipeline/refs/detect_predict.json
    outs:
    - .pipeline/refs/score.json:
        cache: false
        persist: true

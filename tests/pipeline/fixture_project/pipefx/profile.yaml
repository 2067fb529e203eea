profile: test
ingest:
  sequences: [1, 2, 3]
  frames: 3
project:
  scale: 1.0
  delay_s: 0.0
  chunks: 1
captions:
  top_k: 4
  format: json
score:
  predictions: null
  fail: false

# @package _global_
# Sized for a 2-core CPU: the whole DAG in well under an hour.
profile: default          # this profile's name, recorded in the composed config
babble:
  n: 2_000_000
  shards: 8
negatives:
  n: 10_000
sets:
  near: {n: 5000}
  labels: {n: 180_000}    # ~10 min of IK labelling on 2 cores (64 restarts, within reach only)
train:
  epochs: 8
  steps_per_epoch: 700   # 8 x 700 steps of 1024 (D: 4096) rows: ~12 min on 2 CPU cores
  batch_size: 1024
evaluate: {}
grasp: {}
reach_map: {}
place: {}

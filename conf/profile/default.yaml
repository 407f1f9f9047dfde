# @package _global_
# Sized for a 2-core CPU: the whole DAG in under 20 minutes (README: The DAG, by stage).
profile: default          # this profile's name, recorded in the composed config
babble:
  n: 2_000_000
  shards: 8
negatives:
  n: 10_000
sets:
  near: {n: 20_000}
  labels: {n: 90_000}     # ~3 min of IK labelling on 2 cores (64 restarts, within reach only)
train:
  epochs: 4              # the paper's F, I, D (train-nets): no answer of the product uses them;
  steps_per_epoch: 125   # 4 x 125 steps of 1024 (D: 4096) rows, ~2 min on 2 cores: a small but
  batch_size: 1024       # honest paper comparison (evaluate's density-rule and I(x, z) rows;
                         # the paper's scale: profile=paper)
evaluate: {}
grasp: {}
reach_map: {}
place: {}

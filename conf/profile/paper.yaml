# @package _global_
# The paper's scale and recipe (section IV-A): 1e8 babbling samples, 1e5 validation poses,
# batch 1e5, the paper's networks and learning rates. Meant for a GPU.
profile: paper          # this profile's name, recorded in the composed config
defaults:
  - override /recipe: paper

babble:
  n: 100_000_000
  shards: 100
negatives:
  n: 100_000
sets:
  near: {n: 100_000}
  labels: {n: 1_000_000}
train:
  epochs: 50
  steps_per_epoch: 0     # full passes over the 8e7 training rows
  batch_size: 100_000
  d_batch_factor: 1
  eval_samples: 100_000
  validation_max: 100_000
evaluate: {}
grasp: {}
reach_map: {}
place: {}

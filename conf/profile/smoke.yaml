# @package _global_
# CI-sized: the whole DAG in well under three minutes.
profile: smoke          # this profile's name, recorded in the composed config
babble:
  n: 20_000
  shards: 2
negatives:
  n: 200
  restarts: 20
  max_iters: 100
  chunk: 100
sets:
  near: {n: 100, restarts: 20, max_iters: 100, chunk: 100}
  labels: {n: 300, restarts: 10, max_iters: 100, chunk: 150}
train:
  epochs: 2
  steps_per_epoch: 25
  batch_size: 256
  d_batch_factor: 2
  eval_samples: 2000
  validation_max: 2000
  record_poses: 1
  nets:
    f_width: 64
    f_layers: 3
    i_width: 64
    i_layers: 3
    d_hidden_factor: 3
  feasibility: {members: 2, width: 32, layers: 3, steps: 60, batch: 128}
  flow: {layers: 4, width: 32, depth: 2, steps: 60, batch: 256}
evaluate:
  inverse_poses: 200
  diversity_poses: 10
  k: 4
  timing_repeats: 5
  tracik_poses: 10
  query_poses: 10
  query_repeats: 200
  fig4_grid: 6
  fig4_restarts: 10
place:
  step: 0.25
  yaws: 4
  top_k: 2
reach_map:
  voxel: 0.15
  orientations: 16
  check_voxels: 10
  check_orientations: 4
  restarts: 10
  max_iters: 100
grasp:
  n_azimuth: 4
  heights: 1
  elevations_deg: [0.0, 45.0]
  top_rolls: 2
  restarts: 20

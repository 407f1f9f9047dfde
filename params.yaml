# Generated from conf/ (the settings live there): `pipeline params [overrides]`, or by
# `dvc exp run -S key=value` through DVC's Hydra integration (.dvc/config). The DAG's
# stages read this file (`pipeline --params params.yaml <stage>`); edit conf/, not this.
paths:
  babble: data/babble
  validation: data/validation.h5
  validation_near: data/validation_near.h5
  labels: data/labels.h5
  run: runs/default
robot:
  name: panda
  urdf: panda_description/urdf/panda.urdf
  srdf: panda_description/srdf/panda.srdf
  ee_frame: panda_hand_tcp
  locked_joints:
    panda_finger_joint1: 0.0
    panda_finger_joint2: 0.0
  latent_dim: 2
  package_dirs: []
  continuous_range: null
  joint_limits: {}
train:
  recipe: ours
  lr_fi: 0.001
  lr_d: 0.005
  lr_schedule: cosine
  nets:
    f_width: 256
    f_layers: 4
    i_width: 512
    i_layers: 6
    residual: true
    bounded: true
    d_hidden_factor: 6
    d_layers: 4
    d_flows: 1
    wrist_feature: true
  loss:
    q: 1.0
    c: 0.5
    z: 1.0
    fwd: 1.0
    fk: 10.0
    fk_random: 10.0
    rot_weight: 0.2
    mmd_samples: 256
  feasibility:
    enabled: true
    members: 3
    width: 64
    layers: 4
    steps: 8000
    batch: 1024
    lr: 0.002
    min_tpr: 0.997
    calib_fraction: 0.1
    babbled_poses: 0
    max_false_yes: 0.02
  flow:
    enabled: true
    layers: 6
    width: 128
    depth: 3
    noise_max: 0.02
    equivariant: true
    steps: 12000
    batch: 1024
    lr: 0.002
  epochs: 4
  steps_per_epoch: 125
  batch_size: 1024
  d_batch_factor: 4
  x_noise: 0.01
  seed: 0
  device: auto
  threads: 2
  threshold_quantile: 0.01
  eval_samples: 20000
  validation_max: 20000
  record_poses: 3
babble:
  n: 2000000
  shards: 8
  seed: 0
  workers: 2
  block: 65536
  chunk_rows: 32768
  test_fraction: 0.2
  convex_hulls: true
parallel:
  backend: local
  address: null
  local_workers: 0
  connect_timeout: 30.0
ik:
  pos_tol: 0.001
  rot_tol: 0.01
  damping: 0.01
  max_step: 0.5
  stall_iters: 15
negatives:
  n: 10000
  seed: 0
  workers: 2
  restarts: 200
  max_iters: 200
  chunk: 500
  slots: 2048
  prune_unreachable: true
  scene: null
  region:
    kind: box
    box_min:
    - -1.5
    - -1.5
    - -1.5
    box_max:
    - 1.5
    - 1.5
    - 1.5
    radius: 1.05
    z_min: -0.35
    z_max: 1.0
sets:
  near:
    n: 20000
    seed: 1
    region:
      kind: cylinder
      radius: 1.05
      z_min: -0.35
      z_max: 1.35
  labels:
    n: 90000
    seed: 2
    restarts: 64
    chunk: 1000
    region:
      kind: reach
      box_min:
      - -1.1
      - -1.1
      - -0.8
      box_max:
      - 1.1
      - 1.1
      - 1.45
evaluate:
  inverse_poses: 2000
  refine_iters:
  - 1
  - 2
  - 5
  - 10
  diversity_poses: 50
  k: 8
  timing_repeats: 50
  seed: 0
  tracik_poses: 1000
  tracik_timeout: 0.005
  query_poses: 200
  query_repeats: 2000
  fig4_grid: 30
  fig4_restarts: 64
  test_poses: 10000
  ik_poses: 200
  ik_restarts: 200
  ik_iters: 200
  scene: null
  scene_set: null
  scene_labels: null
  scene_query_poses: 300
reach_map:
  voxel: 0.05
  orientations: 256
  seed: 0
  batch: 65536
  slices_z:
  - 0.0
  - 0.3
  - 0.6
  - 0.9
  check_voxels: 300
  check_orientations: 32
  restarts: 64
  max_iters: 200
place:
  tasks: null
  scene: null
  demo_scene: conf/scene/place_workbench.yaml
  out: null
  x_range:
  - -0.5
  - 2.1
  y_range:
  - -1.5
  - 1.5
  step: 0.05
  yaws: 16
  heights:
  - 0.0
  top_k: 5
  batch: 65536
  seed: 0
path:
  paths: null
  scene: null
  demo_scene: conf/scene/workbench.yaml
  out: null
  max_step: 0.25
  starts: 16
  check_between: null
  seed: 0
grasp:
  candidates: null
  scene: conf/scene/grasp_tables.yaml
  object_radius: 0.035
  object_height: 0.12
  object_positions:
  - - 0.8
    - 0.0
    - 0.0
  - - -0.8
    - 0.0
    - 0.0
  n_azimuth: 16
  heights: 3
  elevations_deg:
  - -30.0
  - 0.0
  - 30.0
  - 60.0
  top_rolls: 8
  k: 4
  restarts: 200
  best: 3
  seed: 0
resume: false
profile: default

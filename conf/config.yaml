# Primary config. Composed by the CLI with Hydra's Compose API; validated into
# pipeline.config.Config before any work starts. Override anything from the command line:
#   pipeline babble --n 1e6 robot=ur5 babble.seed=3
defaults:
  - paths
  - robot: panda
  - _self_
  - profile: default   # after _self_: a profile's sizes override the values below

babble:
  n: 2_000_000          # samples (collision-free configurations) in total
  shards: 8             # number of shard files; shard i holds n//shards (+1 for i < n%shards)
  seed: 0
  workers: 2            # local processes; data do not depend on it
  block: 65536          # configurations sampled, collision-checked and FK'd per step
  chunk_rows: 32768     # HDF5 chunk size in rows (32768 x 9 float32 = 1.1 MiB)
  test_fraction: 0.2    # last 20% of each shard's rows form the test split (paper: 80/20)
  convex_hulls: true    # collision on convex hulls of link meshes (only ever rejects more)

ik:
  pos_tol: 1.0e-3       # m
  rot_tol: 1.0e-2       # rad
  damping: 1.0e-2       # Levenberg-Marquardt damping lambda (m or rad)
  max_step: 0.5         # rad, largest joint update per iteration (norm)
  stall_iters: 15       # a restart stops when its error has not improved by 1% in this many iterations

negatives:
  n: 100_000
  seed: 0
  workers: 2
  restarts: 200
  max_iters: 200
  chunk: 500            # poses per work unit (its randomness derives from (seed, unit index))
  slots: 2048           # (pose, restart) pairs solved together in one batch
  prune_unreachable: true  # label poses whose wrist point is beyond the arm's link-length bound without IK
  region:
    kind: box           # box | cylinder
    box_min: [-1.5, -1.5, -1.5]   # m
    box_max: [1.5, 1.5, 1.5]      # m
    radius: 1.05        # m, cylinder around the base z axis
    z_min: -0.35        # m
    z_max: 1.0          # m

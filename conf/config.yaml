# Primary config. Composed by the CLI with Hydra's Compose API; validated into
# pipeline.config.Config before any work starts. Override anything from the command line:
#   pipeline babble --n 1e6 robot=ur5 babble.seed=3
defaults:
  - paths
  - robot: panda
  - recipe: ours      # train.* recipe: ours | paper (the paper's exact setting)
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

parallel:               # where babble and validate-negatives run their units (README: Scaling out)
  backend: local        # local: a process pool of <stage>.workers | dask: a Dask cluster
  address: null         # dask: tcp://scheduler:8786 (null: a LocalCluster on this machine)
  local_workers: 0      # dask LocalCluster size (0: one worker per core)
  connect_timeout: 30.0 # s

ik:
  pos_tol: 1.0e-3       # m
  rot_tol: 1.0e-2       # rad
  damping: 1.0e-2       # multi-start IK (damped least squares) damping lambda (m or rad)
  max_step: 0.5         # rad, largest joint update per iteration (norm)
  stall_iters: 15       # a restart stops when its error has not improved by 1% in this many iterations

negatives:              # the paper's box set (validate-negatives --set box, the default)
  n: 100_000
  seed: 0
  workers: 2
  restarts: 200
  max_iters: 200
  chunk: 500            # poses per work unit (its randomness derives from (seed, unit index))
  slots: 2048           # (pose, restart) pairs solved together in one batch
  prune_unreachable: true  # label poses whose wrist point is beyond the arm's link-length bound without IK
  scene: null           # a scene file (base frame, conf/scene/*.yaml or MoveIt .scene): labels count contact with it
  region:
    kind: box           # box | cylinder
    box_min: [-1.5, -1.5, -1.5]   # m
    box_max: [1.5, 1.5, 1.5]      # m
    radius: 1.05        # m, cylinder around the base z axis
    z_min: -0.35        # m
    z_max: 1.0          # m

# Other labelled sets, each written by `validate-negatives --set NAME` to paths.NAME
# (near -> paths.validation_near): its keys override `negatives` above. Seeds differ from
# the box set's and from each other, so no pose is shared between sets.
sets:
  near:                 # near the arm, where orientation decides (evaluation only)
    n: 20_000           # 5,000 poses held ~1,200 feasible ones: TPR's sampling error (~0.002)
                        # was as large as the margin to the 0.99 goal. ~20 s of IK on 2 cores
    seed: 1
    region: {kind: cylinder, radius: 1.05, z_min: -0.35, z_max: 1.35}
  labels:               # training labels for the feasibility classifier, within the reach bound
    n: 90_000           # its learning curve (docs/figures/learning_curves.png): near-arm TNR at
                        # 99% recall 0.9916 / 0.9939 / 0.9951 from 45k / 90k / 180k labels
    seed: 2
    restarts: 64        # fewer than the evaluation sets' 200: 3.5x cheaper, ~1% label noise
    chunk: 1000
    region: {kind: reach, box_min: [-1.1, -1.1, -0.8], box_max: [1.1, 1.1, 1.45]}

train:
  epochs: 10
  steps_per_epoch: 0    # 0: one pass over the training split per epoch
  batch_size: 1024
  d_batch_factor: 4     # D (cheap) steps on 4x the rows of each batch; F and I on batch_size
  x_noise: 0.01         # Gaussian noise on x for D only (the data lie on a 6-D manifold in 9-D)
  seed: 0
  device: auto          # auto | cpu | cuda
  threads: 2
  threshold_quantile: 0.01   # rho_x / rho_c: 99% of training samples above (paper)
  eval_samples: 20000
  validation_max: 20000
  record_poses: 3
  feasibility:          # the classifier behind feasible(); trained first, on paths.labels
    members: 3          # ensemble members (small residual MLPs on canonical features)
    width: 64           # 64 decides as 128 did on both held-out sets (README), at ~0.85x per query
    layers: 4
    steps: 8000         # ~2 min on 2 cores; 2,000 / 4,000 steps: TNR at 99% recall 0.3 pt lower
    batch: 1024
    lr: 2.0e-3
    min_tpr: 0.997      # threshold: 99.7% recall on the held-out labels. At 99.5% the 20k near
                        # sets' TPR sat up to 0.006 below it (0.9893 on Kinova): a false "no"
                        # drops a feasible target silently, a false "yes" costs one solve()
                        # that fails verification (docs/known-gaps.md)
    calib_fraction: 0.1
    babbled_poses: 0    # > 0: the recall must also hold on this many babbled poses (FK of free
                        # configurations) from the training split. Off: they crowd near singular
                        # poses, not where users ask; they cost the UR5's near TNR 0.996 -> 0.988
                        # and the labels miss no hard positives (docs/known-gaps.md)
    max_false_yes: 0.02 # feasible() answers yes alone where at most 2% of the held-out labels'
                        # yes answers are wrong; below that score it verifies the pose by
                        # solve(k=1) (TIAGo: 12.8% wrong at the recall threshold, near TNR
                        # 0.9788 -> 0.9975; the other arms: 1.0-1.7%, no pose verified)
  flow:                 # the flow p(q | x) behind sample_inverse() and solve(); trained second
    layers: 6           # affine couplings (RealNVP), each an MLP of width x depth; 12: better
                        # seeds (86 vs 78% converge in 5 LM steps), 1.3x the query time
    width: 128
    depth: 3
    noise_max: 0.02     # SoftFlow noise scale range in training (sampling uses 0)
    equivariant: true   # q1 modelled relative to the wrist azimuth
    steps: 12000        # ~7 min on 2 cores (~30 steps/s). Sized by its learning curve
    batch: 1024         # (docs/figures/learning_curves.png): at lr 1e-3, 3,000-12,000 steps
    lr: 2.0e-3          # found 98.6-98.8% with solve(k=1), 24,000 (14 min) 99.6%; lr 2e-3
                        # at 12,000: 99.2% (99.5% with 4 rounds)

evaluate:
  inverse_poses: 2000   # test-split poses for I(x, 0) errors and refinement (paper Fig. 5)
  refine_iters: [1, 2, 5, 10]
  diversity_poses: 50
  k: 8                  # solutions per pose from sample_inverse, and numerical IK restarts
  timing_repeats: 50
  seed: 0
  tracik_poses: 1000    # poses per set also labelled by TRAC-IK (needs the [baselines] extra; 0: skip)
  tracik_timeout: 0.005 # s per TRAC-IK call (its default; up to 3 calls from random seeds per pose)
  query_poses: 200      # reachable poses asked one at a time: solve() vs GeoFIK and TRAC-IK
  query_repeats: 2000   # single feasible() queries per latency figure (median, p99)
  fig4_grid: 30         # Fig. 4: multi-start IK ground truth on grid x grid poses per panel
  fig4_restarts: 64     # restarts per ground-truth pose
  test_poses: 10000     # test-split poses read: the test-split TPR and the 1e4 batch timing
  ik_poses: 200         # poses the multi-start IK baseline is timed on
  ik_restarts: 200      # its restarts per pose (also the coverage reference's)
  ik_iters: 200         # its iterations per restart
  scene: null           # a scene file (base frame): feasible(x, scene=) and solve() on scene_set
  scene_set: null       # poses labelled in that scene (pipeline validate-negatives --scene FILE --out FILE)
  scene_labels: null    # the scene scene_set was labelled in, where not `scene` (a cloud asked, its solids labelled)
  scene_query_poses: 300  # poses asked one at a time in the scene (cost: median, p90)

reach_map:              # pipeline reach-map: the 3D reachability index (fraction of orientations)
  voxel: 0.05           # m, voxel edge
  orientations: 256     # Haar-uniform orientations per voxel
  seed: 0
  batch: 65536          # poses per feasibility call
  slices_z: [0.0, 0.3, 0.6, 0.9]  # m, horizontal slices drawn in reach_map.png
  check_voxels: 300     # random voxels checked against multi-start IK
  check_orientations: 32  # the first 32 orientations, in that check
  restarts: 64          # multi-start IK restarts per checked pose
  max_iters: 200

place:                  # pipeline place-base: where the robot should stand for a set of task poses
  tasks: null           # (n, 4, 4) world-frame task poses: .npz (key poses) or .h5 (dataset poses); null: the demo set
  scene: null           # a world-frame scene file: bases whose footprint or arm touches it are excluded
  demo_scene: conf/scene/place_workbench.yaml  # the demo tasks' bench: the scene when tasks and scene are null
  out: null             # output directory (null: <paths.run>/place)
  x_range: [-0.5, 2.1]  # m, candidate base positions (world frame): all around the demo's
  y_range: [-1.5, 1.5]  # m   bench (x 0.75..1.35 m); the scene excludes what it blocks
  step: 0.05            # m: 53 x 61 positions
  yaws: 16              # base headings over [0, 2 pi): 51,728 candidates in all
  heights: [0.0]        # m, base heights in the world
  top_k: 5              # best candidates certified by solve() on every task pose
  batch: 65536          # queries per feasibility call
  seed: 0

path:                   # pipeline path-check: can the arm follow these tool paths, with which joint path
  paths: null           # .npz ('poses': (T,4,4), (T,7) xyzw or (T,9), or (P,T,...)) or .csv (x,y,z,qx,qy,qz,qw rows); null: the demo seam
  scene: null           # a base-frame scene file the paths are followed in (null: none)
  demo_scene: conf/scene/workbench.yaml  # the demo seam's scene: the scene when paths and scene are null
  out: null             # output directory (null: <paths.run>/path)
  max_step: 0.25        # rad: the largest joint motion between two waypoints
  starts: 16            # diverse start branches searched at most (tracked 4 at a time)
  check_between: null   # rad: also check collisions between waypoints every this much joint motion (null: off)
  seed: 0

grasp:
  candidates: null      # .npz (key poses) or .h5 (dataset poses): (n, 4, 4) object-frame TCP poses
  scene: conf/scene/grasp_tables.yaml  # base-frame scene: the tables the objects stand on (a grasp whose arm touches them is rejected; null: none)
  object_radius: 0.035  # m: an upright can, 7 cm across (the Panda opens to 8 cm)
  object_height: 0.12   # m
  object_positions: [[0.8, 0.0, 0.0], [-0.8, 0.0, 0.0]]   # base frame, as the paper's Fig. 6
  n_azimuth: 16
  heights: 3
  elevations_deg: [-30.0, 0.0, 30.0, 60.0]
  top_rolls: 8
  k: 4
  restarts: 200
  best: 3
  seed: 0

resume: false

# The DAG: babble -> validate-negatives (box, near, labels) -> train -> evaluate -> grasp-demo
# -> summary, train -> reach-map, and grasp-demo -> place-base (where the robot should stand).
#
# Settings live in conf/ (Hydra). params.yaml is their composition: `dvc exp run -S key=value`
# recomposes it through DVC's Hydra integration (.dvc/config), `pipeline params` writes it for
# `dvc repro`. Every stage reads it (`pipeline --params params.yaml ...`) and lists only the
# sections it reads, so a change reruns that stage and what depends on it. Each stage's
# code deps are the pipeline modules its command imports (tests/test_dag_deps.py checks it).

stages:
  babble:
    cmd: pipeline --params params.yaml babble
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/stages/babble.py
      - pipeline/kinematics
      - pipeline/data
      - pipeline/parallel.py
      - pipeline/lifetime.py
      - pipeline/progress.py
    params:
      - babble
      - parallel
      - robot
      - paths.babble
    outs:
      - ${paths.babble}

  # The paper's box set, a near-arm set and the classifier's training labels: the same
  # command with --set; each set's settings live under `sets.<name>` in conf/.
  validate-negatives:
    cmd: pipeline --params params.yaml validate-negatives --set box
    deps: &negatives_deps
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/stages/validate_negatives.py
      - pipeline/regions.py
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/data
      - pipeline/ik/__init__.py
      - pipeline/ik/dls.py
      - pipeline/ik/multistart.py
      - pipeline/ik/native.py
      - pipeline/ik/_native.c
      - pipeline/ik/lm.py
      - pipeline/extension.py
      - pipeline/kinematics
      - pipeline/parallel.py
      - pipeline/lifetime.py
      - pipeline/progress.py
    params: &negatives_params
      - ik
      - negatives
      - sets
      - parallel
      - robot
      - paths
    outs:
      - ${paths.validation}

  validate-near:
    cmd: pipeline --params params.yaml validate-negatives --set near
    deps: *negatives_deps
    params: *negatives_params
    outs:
      - ${paths.validation_near}

  label-poses:
    cmd: pipeline --params params.yaml validate-negatives --set labels
    deps: *negatives_deps
    params: *negatives_params
    outs:
      - ${paths.labels}

  train-feasibility:
    cmd: pipeline --params params.yaml train-feasibility
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/data/jsonio.py
      - pipeline/data/shards.py
      - pipeline/data/staging.py
      - pipeline/data/validation.py
      - pipeline/errors.py
      - pipeline/kinematics/chain.py
      - pipeline/kinematics/collision.py
      - pipeline/kinematics/pose.py
      - pipeline/kinematics/robot.py
      - pipeline/kinematics/srdf.py
      - pipeline/kinematics/urdf.py
      - pipeline/models/checkpoint.py
      - pipeline/models/feasibility.py
      - pipeline/models/mlp.py
      - pipeline/models/protocol.py
      - pipeline/progress.py
      - pipeline/regions.py
      - pipeline/stages/train_feasibility.py
      - pipeline/rundir.py
      - pipeline/training_data.py
      - ${paths.labels}
      - ${paths.babble}
    params:
      - train.feasibility
      - train.seed
      - train.threads
      - robot
      - paths.labels
      - paths.babble
      - paths.run
    outs:
      - ${paths.run}/feasibility.pt

  train-flow:
    cmd: pipeline --params params.yaml train-flow
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/data/jsonio.py
      - pipeline/data/shards.py
      - pipeline/data/staging.py
      - pipeline/distributed.py
      - pipeline/errors.py
      - pipeline/kinematics/chain.py
      - pipeline/kinematics/collision.py
      - pipeline/kinematics/pose.py
      - pipeline/kinematics/robot.py
      - pipeline/kinematics/srdf.py
      - pipeline/kinematics/urdf.py
      - pipeline/lifetime.py
      - pipeline/models/checkpoint.py
      - pipeline/models/density.py
      - pipeline/models/feasibility.py
      - pipeline/models/flow.py
      - pipeline/models/losses.py
      - pipeline/models/mlp.py
      - pipeline/models/nets.py
      - pipeline/models/protocol.py
      - pipeline/models/trainer.py
      - pipeline/progress.py
      - pipeline/training_data.py
      - pipeline/stages/train_flow.py
      - pipeline/rundir.py
      - ${paths.babble}
    params:
      - train.flow
      - train.seed
      - train.threads
      - train.device
      - train.eval_samples
      - train.batch_size
      - train.d_batch_factor
      - robot
      - paths.babble
      - paths.run
    outs:
      - ${paths.run}/flow.pt

  train-nets:
    cmd: pipeline --params params.yaml train-nets
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/data/jsonio.py
      - pipeline/data/shards.py
      - pipeline/data/staging.py
      - pipeline/data/validation.py
      - pipeline/distributed.py
      - pipeline/errors.py
      - pipeline/kinematics/chain.py
      - pipeline/kinematics/collision.py
      - pipeline/kinematics/contact.py
      - pipeline/kinematics/pose.py
      - pipeline/kinematics/robot.py
      - pipeline/kinematics/srdf.py
      - pipeline/kinematics/urdf.py
      - pipeline/lifetime.py
      - pipeline/models/checkpoint.py
      - pipeline/models/density.py
      - pipeline/models/losses.py
      - pipeline/models/mlp.py
      - pipeline/models/nets.py
      - pipeline/models/protocol.py
      - pipeline/models/trainer.py
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/progress.py
      - pipeline/recording/mcap_rec.py
      - pipeline/recording/meshes.py
      - pipeline/recording/recorder.py
      - pipeline/recording/rerun_rec.py
      - pipeline/training_data.py
      - pipeline/stages/train_nets.py
      - pipeline/rundir.py
      - ${paths.babble}
      - ${paths.validation}
    params:
      - train.recipe
      - train.epochs
      - train.steps_per_epoch
      - train.batch_size
      - train.d_batch_factor
      - train.lr_fi
      - train.lr_d
      - train.lr_schedule
      - train.x_noise
      - train.seed
      - train.device
      - train.threads
      - train.threshold_quantile
      - train.eval_samples
      - train.validation_max
      - train.record_poses
      - train.nets
      - train.loss
      - robot
      - paths.babble
      - paths.validation
      - paths.run
    outs:
      - ${paths.run}/model.pt
      - ${paths.run}/checkpoint.pt
      - ${paths.run}/config.yaml
      - ${paths.run}/train.rrd
      - ${paths.run}/train.mcap
      - ${paths.run}/metrics.json:
          cache: false
      - ${paths.run}/curves.json:
          cache: false

  export:
    cmd: pipeline --params params.yaml export
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/data/jsonio.py
      - pipeline/data/staging.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/kinematics/chain.py
      - pipeline/kinematics/pose.py
      - pipeline/models/checkpoint.py
      - pipeline/models/density.py
      - pipeline/models/engines.py
      - pipeline/models/feasibility.py
      - pipeline/models/flow.py
      - pipeline/graphexec/__init__.py
      - pipeline/graphexec/_kernel.c
      - pipeline/graphexec/executor.py
      - pipeline/models/inference.py
      - pipeline/models/mlp.py
      - pipeline/models/nets.py
      - pipeline/models/protocol.py
      - pipeline/stages/export.py
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
    params:
      - paths.run
    outs:
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx

  evaluate:
    cmd: pipeline --params params.yaml evaluate
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/stages/evaluate
      - pipeline/metrics.py
      - pipeline/figures.py
      - pipeline/latency.py
      - pipeline/reachmap.py
      - pipeline/regions.py
      - pipeline/data
      - pipeline/graphexec
      - pipeline/models
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/paths.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/solve.py
      - pipeline/kinematics
      - pipeline/baselines
      - pipeline/ik
      - pipeline/recording
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
      - ${paths.validation}
      - ${paths.validation_near}
      - ${paths.babble}
    params:
      - evaluate
      - ik
      - negatives
      - train
      - robot
      - paths
    outs:
      - ${paths.run}/eval/figures
      - ${paths.run}/eval/poses.rrd
      - ${paths.run}/eval/metrics.json:
          cache: false
      - ${paths.run}/eval/roc.json:
          cache: false

  grasp-demo:
    cmd: pipeline --params params.yaml grasp-demo
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/stages/grasp_demo.py
      - pipeline/grasps.py
      - pipeline/data
      - pipeline/graphexec
      - pipeline/models
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/paths.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/solve.py
      - pipeline/ik
      - pipeline/kinematics
      - pipeline/metrics.py
      - pipeline/figures.py
      - pipeline/recording
      - pipeline/regions.py
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
      - ${grasp.scene}
    params:
      - grasp
      - ik
      - robot
      - paths.run
    outs:
      - ${paths.run}/grasp/grasp.rrd
      - ${paths.run}/grasp/grasp.png
      - ${paths.run}/grasp/report.json:
          cache: false

  summary:
    cmd: pipeline --params params.yaml summary
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/stages/summary.py
      - pipeline/summary.py
      - pipeline/data
      - ${paths.run}/eval/metrics.json
      - ${paths.run}/grasp/report.json
      - ${paths.run}/path/report.json
    params:
      - paths.run
    metrics:  # cached by DVC, so commits and experiments compare it without git tracking it
      - ${paths.run}/summary.json

  reach-map:
    cmd: pipeline --params params.yaml reach-map
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/stages/reach_map.py
      - pipeline/progress.py
      - pipeline/reachmap.py
      - pipeline/data
      - pipeline/figures.py
      - pipeline/recording
      - pipeline/graphexec
      - pipeline/models
      - pipeline/ik
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/paths.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/solve.py
      - pipeline/regions.py
      - pipeline/kinematics
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
    params:
      - reach_map
      - ik
      - robot
      - paths.run
    outs:
      - ${paths.run}/reach_map/reach_map.h5
      - ${paths.run}/reach_map/reach_map.png
      - ${paths.run}/reach_map/reach_map.rrd
      - ${paths.run}/reach_map/report.json:
          cache: false

  place-base:
    cmd: pipeline --params params.yaml place-base
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/stages/place_base.py
      - pipeline/progress.py
      - pipeline/placement.py
      - pipeline/grasps.py
      - pipeline/data
      - pipeline/regions.py
      - pipeline/figures.py
      - pipeline/recording
      - pipeline/graphexec
      - pipeline/models
      - pipeline/scene.py
      - pipeline/clouds.py
      - pipeline/paths.py
      - pipeline/shapes.py
      - pipeline/scene_moveit.py
      - pipeline/solve.py
      - pipeline/ik/__init__.py
      - pipeline/ik/_native.c
      - pipeline/ik/dls.py
      - pipeline/ik/lm.py
      - pipeline/ik/native.py
      - pipeline/kinematics
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
      - ${paths.run}/grasp/report.json
      - ${place.demo_scene}
    params:
      - place
      - ik
      - robot
      - paths.run
    outs:
      - ${paths.run}/place/heatmap.png
      - ${paths.run}/place/place.rrd
      - ${paths.run}/place/report.json:
          cache: false

  # The demo seam across the workbench (conf/scene/workbench.yaml): followed or where it breaks.
  path-check:
    cmd: pipeline --params params.yaml path-check
    deps:
      - pipeline/__init__.py
      - pipeline/checks.py
      - pipeline/cli.py
      - pipeline/compose.py
      - pipeline/config.py
      - pipeline/counts.py
      - pipeline/models/specs.py
      - pipeline/errors.py
      - pipeline/extension.py
      - pipeline/stages/path_check.py
      - pipeline/progress.py
      - pipeline/paths.py
      - pipeline/shapes.py
      - pipeline/clouds.py
      - pipeline/data
      - pipeline/regions.py
      - pipeline/recording
      - pipeline/graphexec
      - pipeline/models
      - pipeline/scene.py
      - pipeline/scene_moveit.py
      - pipeline/solve.py
      - pipeline/ik/__init__.py
      - pipeline/ik/_native.c
      - pipeline/ik/dls.py
      - pipeline/ik/lm.py
      - pipeline/ik/native.py
      - pipeline/kinematics
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.pt
      - ${paths.run}/flow.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
      - ${path.demo_scene}
    params:
      - path
      - ik
      - robot
      - paths.run
    outs:
      - ${paths.run}/path/path.rrd
      - ${paths.run}/path/report.json:
          cache: false

# `dvc plots show` -> dvc_plots/index.html: training curves per epoch and the ROC.
plots:
  - training losses (held-out test split):
      template: linear
      x: epoch
      y:
        ${paths.run}/curves.json: [test/L_q, test/L_fk, test/L_fk_random]
      title: "Training: test losses per epoch"
      x_label: epoch
      y_label: loss
  - density loss:
      template: linear
      x: epoch
      y:
        ${paths.run}/curves.json: test/L_d
      title: "Training: density loss L_d (negative log-likelihood) per epoch"
      x_label: epoch
      y_label: L_d
  - feasibility during training:
      template: linear
      x: epoch
      y:
        ${paths.run}/curves.json: [val/TPR, val/TNR, test/TPR]
      title: "Training: feasibility TPR / TNR per epoch (validation set, test split)"
      x_label: epoch
      y_label: rate
  - inverse error during training:
      template: linear
      x: epoch
      y:
        ${paths.run}/curves.json: inverse/pos_err_median_mm
      title: "Training: I(x, 0) median position error per epoch"
      x_label: epoch
      y_label: mm
  - ROC (near-arm set):
      template: simple
      x: fpr
      y:
        ${paths.run}/eval/roc.json: tpr
      title: "Feasibility ROC on the near-arm set (classifier)"
      x_label: false positive rate
      y_label: true positive rate

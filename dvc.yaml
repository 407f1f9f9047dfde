# The DAG: babble -> validate-negatives (box, near, labels) -> train -> evaluate -> grasp-demo,
# train -> reach-map, and grasp-demo -> place-base (where the robot should stand).
# Paths come from conf/paths.yaml (the same file the CLI composes), so each path is
# written once. Settings live in conf/ (Hydra); params.yaml picks the profile. Each stage
# lists only the config sections it reads, so changing one reruns that stage and what
# depends on it.
vars:
  - conf/paths.yaml

stages:
  babble:
    cmd: pipeline babble profile=${profile}
    deps:
      - pipeline/stages/babble.py
      - pipeline/kinematics
      - pipeline/data/shards.py
      - pipeline/data/staging.py
      - conf/robot
    params:
      - profile
      - conf/config.yaml:
          - babble
      - conf/profile/${profile}.yaml:
          - babble
    outs:
      - ${paths.babble}

  # The paper's box set, a near-arm set and the classifier's training labels: the same
  # command with --set; each set's settings live under `sets.<name>` in conf/.
  validate-negatives:
    cmd: pipeline validate-negatives --set box profile=${profile}
    deps: &negatives_deps
      - pipeline/stages/negatives.py
      - pipeline/regions.py
      - pipeline/data/validation.py
      - pipeline/ik.py
      - pipeline/kinematics
      - conf/robot
    params: &negatives_params
      - profile
      - conf/config.yaml:
          - ik
          - negatives
          - sets
      - conf/profile/${profile}.yaml:
          - negatives
          - sets
    outs:
      - ${paths.validation}

  validate-near:
    cmd: pipeline validate-negatives --set near profile=${profile}
    deps: *negatives_deps
    params: *negatives_params
    outs:
      - ${paths.validation_near}

  label-poses:
    cmd: pipeline validate-negatives --set labels profile=${profile}
    deps: *negatives_deps
    params: *negatives_params
    outs:
      - ${paths.labels}

  train:
    cmd: pipeline train profile=${profile}
    deps:
      - pipeline/stages/train.py
      - pipeline/models
      - pipeline/kinematics
      - pipeline/recording
      - pipeline/data
      - conf/robot
      - conf/recipe
      - ${paths.babble}
      - ${paths.validation}
      - ${paths.labels}
    params:
      - profile
      - conf/config.yaml:
          - train
      - conf/profile/${profile}.yaml:
          - train
    outs:
      - ${paths.run}/model.pt
      - ${paths.run}/feasibility.onnx
      - ${paths.run}/inverse.onnx
      - ${paths.run}/checkpoint.pt
      - ${paths.run}/config.yaml
      - ${paths.run}/train.rrd
      - ${paths.run}/train.mcap
    metrics:
      - ${paths.run}/metrics.json:
          cache: false
    plots:
      - ${paths.run}/curves.json:
          x: epoch
          cache: false

  evaluate:
    cmd: pipeline evaluate profile=${profile}
    deps:
      - pipeline/stages/evaluate.py
      - pipeline/metrics.py
      - pipeline/figures.py
      - pipeline/latency.py
      - pipeline/reachmap.py
      - pipeline/regions.py
      - pipeline/data
      - pipeline/models
      - pipeline/solve.py
      - pipeline/kinematics
      - pipeline/baselines
      - pipeline/ik.py
      - ${paths.run}/model.pt
      - ${paths.validation}
      - ${paths.validation_near}
      - ${paths.babble}
    params:
      - profile
      - conf/config.yaml:
          - evaluate
          - ik
      - conf/profile/${profile}.yaml:
          - evaluate
    outs:
      - ${paths.run}/eval/figures
      - ${paths.run}/eval/poses.rrd
    metrics:
      - ${paths.run}/eval/metrics.json:
          cache: false
    plots:
      - ${paths.run}/eval/roc.json:
          x: fpr
          y: tpr
          cache: false

  grasp-demo:
    cmd: pipeline grasp-demo profile=${profile}
    deps:
      - pipeline/stages/grasp.py
      - pipeline/grasps.py
      - pipeline/data
      - pipeline/models
      - pipeline/solve.py
      - pipeline/ik.py
      - ${paths.run}/model.pt
    params:
      - profile
      - conf/config.yaml:
          - grasp
          - ik
      - conf/profile/${profile}.yaml:
          - grasp
    outs:
      - ${paths.run}/grasp/grasp.rrd
      - ${paths.run}/grasp/grasp.png
    metrics:
      - ${paths.run}/grasp/report.json:
          cache: false

  reach-map:
    cmd: pipeline reach-map profile=${profile}
    deps:
      - pipeline/stages/reachmap.py
      - pipeline/reachmap.py
      - pipeline/data
      - pipeline/figures.py
      - pipeline/recording
      - pipeline/models
      - pipeline/ik.py
      - pipeline/regions.py
      - pipeline/kinematics
      - ${paths.run}/model.pt
    params:
      - profile
      - conf/config.yaml:
          - reach_map
          - ik
      - conf/profile/${profile}.yaml:
          - reach_map
    outs:
      - ${paths.run}/reach_map/reach_map.h5
      - ${paths.run}/reach_map/reach_map.png
      - ${paths.run}/reach_map/reach_map.rrd
    metrics:
      - ${paths.run}/reach_map/report.json:
          cache: false

  place-base:
    cmd: pipeline place-base profile=${profile}
    deps:
      - pipeline/stages/place.py
      - pipeline/placement.py
      - pipeline/grasps.py
      - pipeline/data
      - pipeline/regions.py
      - pipeline/figures.py
      - pipeline/recording
      - pipeline/models
      - pipeline/solve.py
      - pipeline/ik.py
      - pipeline/kinematics
      - ${paths.run}/model.pt
      - ${paths.run}/grasp/report.json
    params:
      - profile
      - conf/config.yaml:
          - place
          - ik
      - conf/profile/${profile}.yaml:
          - place
    outs:
      - ${paths.run}/place/heatmap.png
      - ${paths.run}/place/place.rrd
    metrics:
      - ${paths.run}/place/report.json:
          cache: false

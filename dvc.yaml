# The DAG. Paths come from conf/paths.yaml (the same file the CLI composes), so each path
# is written once. Settings live in conf/ (Hydra); params.yaml picks the profile.
vars:
  - conf/paths.yaml

stages:
  babble:
    cmd: pipeline babble profile=${profile}
    deps:
      - pipeline/stages/babble.py
      - pipeline/kinematics
      - pipeline/data/shards.py
      - conf/robot
    params:
      - profile
      - conf/config.yaml:
          - babble
      - conf/profile/${profile}.yaml:
          - babble
    outs:
      - ${paths.babble}

  validate-negatives:
    cmd: pipeline validate-negatives profile=${profile}
    deps:
      - pipeline/stages/negatives.py
      - pipeline/ik.py
      - pipeline/kinematics
      - conf/robot
    params:
      - profile
      - conf/config.yaml:
          - ik
          - negatives
      - conf/profile/${profile}.yaml:
          - negatives
    outs:
      - ${paths.validation}

# Every path the stages read or write. dvc.yaml reads this same file through `vars`,
# so each path is written once.
paths:
  babble: data/babble
  validation: data/validation.h5        # the paper's box set (validate-negatives --set box)
  validation_near: data/validation_near.h5  # near the arm (--set near)
  labels: data/labels.h5                # training labels for the feasibility classifier (--set labels)
  run: runs/default

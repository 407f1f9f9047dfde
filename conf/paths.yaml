# Every path the stages read or write. dvc.yaml reads this same file through `vars`,
# so each path is written once.
paths:
  babble: data/babble
  validation: data/validation.h5
  run: runs/default

# Read by dvc.yaml: every stage passes `profile=${profile}` to the pipeline command.
# smoke: CI-sized (whole DAG in minutes); default: this 2-core CPU; paper: the paper's scale.
profile: default

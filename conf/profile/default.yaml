# @package _global_
# Sized for a 2-core CPU: the whole DAG in well under an hour.
babble:
  n: 2_000_000
  shards: 8
negatives:
  n: 10_000

# @package _global_
# CI-sized: the whole DAG in well under three minutes.
babble:
  n: 20_000
  shards: 2
negatives:
  n: 200
  restarts: 20
  max_iters: 100
  chunk: 100

# @package _global_
# The paper's scale (section IV-A): 1e8 babbling samples, 1e5 validation poses.
babble:
  n: 100_000_000
  shards: 100
negatives:
  n: 100_000

"""What the training stages share: the babbled shards, checked, and batches streamed from
them (no file is written here)."""

from __future__ import annotations

from pathlib import Path

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.errors import PipelineError
from pipeline.progress import Progress


def open_data(cfg: Config, verify: bool = True) -> sh.Manifest:
    """The shards, checked: robot, enough rows for a batch, every content checksum."""
    t = cfg.train
    manifest = sh.read_manifest(Path(cfg.paths.babble))
    if manifest.meta.get("robot") != cfg.robot.name:
        raise PipelineError(
            f"{cfg.paths.babble}: shards are for robot {manifest.meta.get('robot')!r}, config says {cfg.robot.name!r}"
        )
    from pipeline.kinematics.robot import load_robot

    names, ours = list(manifest.meta["joint_names"]), list(load_robot(cfg.robot).joint_names)
    if names != ours:  # a manifest relabelled to another robot
        raise PipelineError(
            f"{cfg.paths.babble}: shards hold joints {names}, robot {cfg.robot.name!r} has {ours}"
        )
    if manifest.count("train") < t.batch_size * t.d_batch_factor:
        raise PipelineError(
            f"training split has {manifest.count('train')} rows, fewer than one batch "
            f"({t.batch_size} x d_batch_factor {t.d_batch_factor})"
        )
    if verify:
        with Progress(manifest.count(), "verify shards", unit="rows") as bar:
            sh.verify_manifest(manifest, bar.advance)
    return manifest


def cycle(manifest, rows: int, rng, steps: int, shard_ids: list[int] | None = None):
    """Exactly ``steps`` shuffled batches of ``rows``, cycling over the given shards (every
    rank takes the same number of steps, so no rank waits forever in an all-reduce)."""
    n = 0
    while True:
        for b in sh.iter_batches(manifest, "train", rows, rng, shard_ids=shard_ids):
            yield b
            n += 1
            if n >= steps:
                return

"""Stage ``babble``: motor babbling into HDF5 shards.

Uniform joint samples inside the limits; self-colliding ones are discarded (and counted);
the end-effector pose of each kept sample is encoded as x (9,). Shard i is filled to
exactly its share of n and its randomness derives from (seed, i) alone, so the data do not
depend on the number of workers. Re-running skips shards that verify, regenerates missing
or corrupt ones and removes leftovers of an interrupted run.
"""

from __future__ import annotations

import errno
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.errors import DataError, PipelineError
from pipeline.parallel import report, run_units
from pipeline.progress import Progress

_CACHE: dict = {}


def _robot_and_checker(cfg: Config):
    """Per-process cache: loading the robot and convex hulls costs ~0.1 s."""
    key = (repr(cfg.robot), cfg.babble.convex_hulls)
    if key not in _CACHE:
        from pipeline.kinematics.collision import SelfCollisionChecker
        from pipeline.kinematics.robot import load_robot

        robot = load_robot(cfg.robot)
        _CACHE.clear()
        _CACHE[key] = (robot, SelfCollisionChecker(robot, cfg.babble.convex_hulls, threads=1))
    return _CACHE[key]


def shard_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of shard ``index``: a function of (seed, index) only."""
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def sample_block(robot, checker, rng: np.random.Generator, block: int, need: int):
    """Draw ``block`` configurations, drop self-colliding ones, keep at most ``need``.

    Returns (q (k,nq), x (k,9), rejected): ``rejected`` counts collisions among the draws
    up to the last kept one, so totals are exact.
    """
    Q = robot.sample_q(rng, block)
    coll = checker.in_collision(Q)
    free = np.flatnonzero(~coll)
    take = free[:need]
    if len(take) == 0:
        return Q[:0], np.zeros((0, 9)), int(coll.sum())
    rejected = int(coll[: take[-1] + 1].sum()) if len(take) < len(free) else int(coll.sum())
    q = Q[take]
    return q, robot.fk(q), rejected


@dataclass(frozen=True)
class ShardResult:
    entry: sh.ShardEntry
    rejected: int
    skipped: bool
    seconds: float


def expected_attrs(cfg: Config, index: int, n: int) -> dict:
    b = cfg.babble
    return {
        "robot": cfg.robot.name, "ee_frame": cfg.robot.ee_frame, "seed": b.seed,
        "shard_index": index, "n_shards": b.shards, "n_samples": n,
        "format_version": sh.FORMAT_VERSION, "convex_hulls": b.convex_hulls,
    }  # fmt: skip


def make_shard(cfg: Config, out: str, index: int, n: int, known: str | None) -> ShardResult:
    """Ensure shard ``index`` with ``n`` rows exists and verifies; build it if not.

    ``known`` is the checksum the manifest lists for it (None if unlisted).
    """
    t0 = time.perf_counter()
    path = Path(out) / sh.shard_name(index)
    expect = expected_attrs(cfg, index, n)
    split = sh.split_rows(n, cfg.babble.test_fraction)
    if path.exists():
        try:
            digest = sh.verify_shard(path, expect)
            if known is None or digest == known:
                rejected = int(sh.read_attrs(path)["n_rejected_collision"])
                report(n)
                entry = sh.ShardEntry(index, path.name, n, digest, split)
                return ShardResult(entry, rejected, True, time.perf_counter() - t0)
        except DataError:
            pass
        path.unlink()
    robot, checker = _robot_and_checker(cfg)
    attrs = {
        **expect, "joint_names": robot.joint_names, "lower": robot.lower, "upper": robot.upper,
        "dtype": "float32", "x_layout": "px py pz R00 R10 R20 R01 R11 R21",
        "units": "q: rad, x position: m",
    }  # fmt: skip
    rng = shard_rng(cfg.babble.seed, index)
    rejected = 0
    with sh.ShardWriter(path, n, robot.nq, attrs, cfg.babble.chunk_rows) as w:
        while w.filled < n:
            q, x, r = sample_block(robot, checker, rng, cfg.babble.block, n - w.filled)
            w.append(q, x)
            rejected += r
            report(len(q))
        digest = w.commit({"n_rejected_collision": rejected})
    entry = sh.ShardEntry(index, path.name, n, digest, split)
    return ShardResult(entry, rejected, False, time.perf_counter() - t0)


def prepare_output(out: Path) -> None:
    """Create the output directory; refuse a file; remove temp files of interrupted runs."""
    if out.exists() and not out.is_dir():
        raise PipelineError(f"--out {out}: is a file, expected a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PipelineError(f"--out {out}: cannot create directory ({e.strerror})") from None
    for p in out.iterdir():
        if ".tmp-" in p.name:
            p.unlink()


def manifest_meta(cfg: Config, robot) -> dict:
    b = cfg.babble
    return {
        "robot": cfg.robot.name, "ee_frame": cfg.robot.ee_frame,
        "joint_names": robot.joint_names, "lower": robot.lower.tolist(),
        "upper": robot.upper.tolist(), "latent_dim": cfg.robot.latent_dim, "seed": b.seed,
        "n_shards": b.shards, "n_total": b.n, "test_fraction": b.test_fraction,
        "convex_hulls": b.convex_hulls,
    }  # fmt: skip


def run(cfg: Config) -> dict:
    """Run the stage; returns the summary dict (also printed)."""
    from pipeline.kinematics.robot import load_robot

    b = cfg.babble
    out = Path(cfg.paths.babble)
    robot = load_robot(cfg.robot)  # fail fast on robot files before any work
    prepare_output(out)
    for idx, p in sh.list_shard_files(out).items():
        if idx >= b.shards:
            p.unlink()  # left over from a run with more shards
    known: dict[int, str] = {}
    try:
        old = sh.read_manifest(out, require_complete=False)
        if old.meta.get("n_shards") == b.shards and old.meta.get("seed") == b.seed:
            known = {e.index: e.checksum for e in old.shards}
    except DataError:
        pass
    meta = manifest_meta(cfg, robot)
    sizes = sh.shard_sizes(b.n, b.shards)
    entries: dict[int, sh.ShardEntry] = {}
    rejected = skipped = 0
    t0 = time.perf_counter()
    units = [(cfg, str(out), i, sizes[i], known.get(i)) for i in range(b.shards)]
    sh.write_manifest(out, meta, [])
    try:
        with Progress(b.n, "babble", unit="samples") as bar:
            for _, res in run_units(make_shard, units, b.workers, bar.advance):
                entries[res.entry.index] = res.entry
                rejected += res.rejected
                skipped += res.skipped
                sh.write_manifest(out, meta, list(entries.values()))
    except OSError as e:
        code = errno.errorcode.get(e.errno or 0, "")
        raise PipelineError(
            f"babble: cannot write shards to {out}: {e.strerror or e} {f'({code})' if code else ''}"
        ) from None
    dt = time.perf_counter() - t0
    size = sum((out / e.file).stat().st_size for e in entries.values())
    drawn = b.n + rejected
    summary = {
        "samples": b.n, "shards": b.shards, "skipped_shards": skipped,
        "rejected_collision": rejected, "rejection_rate": rejected / drawn,
        "seconds": dt, "samples_per_s": b.n / dt, "bytes": size, "out": str(out),
    }  # fmt: skip
    print(
        f"babble: {b.n:,} samples in {b.shards} shards ({skipped} already complete) -> {out}\n"
        f"  self-collision rejected {rejected:,} of {drawn:,} drawn ({100 * rejected / drawn:.2f}%)\n"
        f"  {dt:.1f} s, {b.n / dt:,.0f} samples/s, {size / 2**20:,.1f} MiB on disk",
        file=sys.stdout,
    )
    return summary

"""Stage ``babble``: motor babbling into HDF5 shards.

Uniform joint samples inside the limits; self-colliding ones are discarded (and counted);
the end-effector pose of each kept sample is encoded as x (9,). Shard i is filled to
exactly its share of n and its randomness derives from (seed, i) alone, so the data do not
depend on the number of workers. Re-running skips shards that verify, regenerates missing
or corrupt ones and removes leftovers of an interrupted run.
"""

from __future__ import annotations

import re
import sys
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.data.staging import output_lock, require_free_space
from pipeline.errors import DataError, PipelineError, io_reason
from pipeline.parallel import open_backend, report, run_units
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


MIN_FREE_FRACTION = 0.01  # below this share of collision-free draws, babble stops
STARVE_DRAWS = 20_000  # ... once this many configurations were drawn (a second or two)


def starving(robot, checker, rng: np.random.Generator, drawn: int, kept: int) -> None:
    """Stop a shard whose sampling starves: when fewer than :data:`MIN_FREE_FRACTION` of
    the ``drawn`` configurations examined (the kept ones and the collisions among them) were
    collision-free, one :class:`PipelineError` naming the
    collision pairs that touch most often (over 200 fresh draws), instead of a loop that
    never fills its shard."""
    if drawn < STARVE_DRAWS or kept >= MIN_FREE_FRACTION * drawn:
        return
    q = robot.sample_q(rng, 200)
    top = checker.pair_counts(q)[:3]
    pairs = ", ".join(f"{a} - {b} ({c / len(q):.0%})" for a, b, c in top) or "none"
    raise PipelineError(
        f"babble: only {kept:,} of {drawn:,} sampled configurations are free of self-collision "
        f"(under {MIN_FREE_FRACTION:.0%}); the pairs that collide most: {pairs}. Disable pairs "
        "that always touch (adjacent links) in the robot's SRDF (robot.srdf)"
    )


@dataclass(frozen=True)
class ShardResult:
    entry: sh.ShardEntry
    rejected: int
    skipped: bool
    seconds: float


def expected_attrs(cfg: Config, index: int, n: int) -> dict:
    b = cfg.babble
    return {
        "robot": cfg.robot.name,
        "ee_frame": cfg.robot.ee_frame,
        "seed": b.seed,
        "shard_index": index,
        "n_shards": b.shards,
        "n_samples": n,
        "format_version": sh.FORMAT_VERSION,
        "convex_hulls": b.convex_hulls,
    }


def make_shard(
    cfg: Config, out: str, index: int, n: int, known: str | None, owned: bool = False
) -> ShardResult:
    """Ensure shard ``index`` with ``n`` rows exists and verifies; build it if not.

    ``known`` is the checksum the manifest lists for it (None if unlisted); ``owned``
    says the previous manifest listed the file, so a copy that fails to verify is ours
    to replace. A file of that name that is neither ours nor a valid shard is left alone
    and reported.
    """
    t0 = time.perf_counter()
    path = Path(out) / sh.shard_name(index)
    expect = expected_attrs(cfg, index, n)
    split = sh.split_rows(n, cfg.babble.test_fraction)
    if path.exists() or path.is_symlink():
        if not path.is_file() or path.is_symlink():
            raise PipelineError(f"{path}: exists and is not a shard file (move it away)")
        try:
            digest = sh.verify_shard(path, expect)
            if known is None or digest == known:
                rejected = int(sh.read_attrs(path)["n_rejected_collision"])
                report(n)
                entry = sh.ShardEntry(index, path.name, n, digest, split)
                return ShardResult(entry, rejected, True, time.perf_counter() - t0)
            owned = True  # a valid shard of ours, made with other settings
        except DataError:
            if not (owned or _looks_like_ours(path)):
                raise PipelineError(
                    f"{path}: exists but was not written by babble (move it away)"
                ) from None
        path.unlink()
    robot, checker = _robot_and_checker(cfg)
    attrs = {
        **expect,
        "joint_names": robot.joint_names,
        "lower": robot.lower,
        "upper": robot.upper,
        "dtype": "float32",
        "x_layout": "px py pz R00 R10 R20 R01 R11 R21",
        "units": "q: rad, x position: m",
    }
    rng = shard_rng(cfg.babble.seed, index)
    rejected = 0
    with sh.ShardWriter(path, n, robot.nq, attrs, cfg.babble.chunk_rows) as w:
        while w.filled < n:
            q, x, r = sample_block(robot, checker, rng, cfg.babble.block, n - w.filled)
            w.append(q, x)
            rejected += r
            starving(robot, checker, rng, w.filled + rejected, w.filled)
            report(len(q))
        digest = w.commit({"n_rejected_collision": rejected})
    entry = sh.ShardEntry(index, path.name, n, digest, split)
    return ShardResult(entry, rejected, False, time.perf_counter() - t0)


_OWN_TMP = re.compile(r"^(shard-\d{5}\.h5|manifest\.json)\.tmp-\d+$")
LOCK = ".babble.lock"


def _looks_like_ours(path: Path) -> bool:
    """An HDF5 file carrying this format's attrs (a shard of ours that lost its checksum,
    e.g. a flipped byte), as opposed to a user's file that happens to share the name."""
    try:
        attrs = sh.read_attrs(path)
    except DataError:
        return False
    return "format_version" in attrs and "shard_index" in attrs and "robot" in attrs


def prepare_output(out: Path) -> None:
    """Create the output directory; refuse a file. (Nothing in it is deleted here: that
    waits for the lock, :func:`remove_own_tmp`.)"""
    if out.exists() and not out.is_dir():
        raise PipelineError(f"--out {out}: is a file, expected a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PipelineError(f"--out {out}: cannot create directory ({e.strerror})") from None


def remove_own_tmp(out: Path) -> None:
    """Remove this tool's own temporary files left by an interrupted run
    (``shard-NNNNN.h5.tmp-PID``, ``manifest.json.tmp-PID``), with the output's lock held: a
    second babble never deletes the files a running one is writing. Nothing else in the
    directory is touched."""
    for p in out.iterdir():
        if _OWN_TMP.match(p.name) and p.is_file() and not p.is_symlink():
            p.unlink()


def manifest_meta(cfg: Config, robot) -> dict:
    b = cfg.babble
    return {
        "robot": cfg.robot.name,
        "ee_frame": cfg.robot.ee_frame,
        "joint_names": robot.joint_names,
        "lower": robot.lower.tolist(),
        "upper": robot.upper.tolist(),
        "latent_dim": cfg.robot.latent_dim,
        "seed": b.seed,
        "n_shards": b.shards,
        "n_total": b.n,
        "test_fraction": b.test_fraction,
        "convex_hulls": b.convex_hulls,
        "srdf": str(robot.srdf_path) if robot.srdf_text is None else COMPUTED_SRDF,
    }


COMPUTED_SRDF = "robot.srdf"  # beside the shards: the pairs a robot without them was babbled with


def _write_shards(cfg: Config, out: Path, robot) -> tuple[dict, int, int, float]:
    """Make every shard (skipping those that verify); the manifest is rewritten after each
    completed shard and never lists an incomplete one. Returns (entries, rejected,
    skipped, seconds)."""
    b = cfg.babble
    known: dict[int, str] = {}
    listed: set[str] = set()
    try:
        old = sh.read_manifest(out, require_complete=False)
        listed = {e.file for e in old.shards}
        if old.meta.get("n_shards") == b.shards and old.meta.get("seed") == b.seed:
            known = {e.index: e.checksum for e in old.shards}
    except DataError:
        pass
    for idx, p in sh.list_shard_files(out).items():
        if idx >= b.shards and p.name in listed and p.is_file():
            p.unlink()  # written by an earlier run of ours with more shards
    missing = [i for i in range(b.shards) if not (out / sh.shard_name(i)).is_file()]
    sizes = sh.shard_sizes(b.n, b.shards)
    need = sum(sizes[i] for i in missing) * (robot.nq + 9) * 4 * 105 // 100 + (1 << 20)
    require_free_space(out, need, f"babble ({len(missing)} shards to write)")
    meta = manifest_meta(cfg, robot)
    entries: dict[int, sh.ShardEntry] = {}
    rejected = skipped = 0
    t0 = time.perf_counter()
    units = [
        (cfg, str(out), i, sizes[i], known.get(i), sh.shard_name(i) in listed)
        for i in range(b.shards)
    ]
    try:
        with (
            Progress(b.n, "babble", unit="samples") as bar,
            open_backend(cfg.parallel, b.workers, bar.advance) as backend,
        ):
            # stale until the first shard completes; removed only once the backend is up,
            # so a cluster that cannot be reached leaves the previous complete manifest
            (out / sh.MANIFEST).unlink(missing_ok=True)
            for _, res in run_units(
                make_shard, units, backend, bar.advance, lambda r: r.entry.count
            ):
                entries[res.entry.index] = res.entry
                rejected += res.rejected
                skipped += res.skipped
                sh.write_manifest(out, meta, list(entries.values()))
    except BrokenProcessPool:
        raise PipelineError(
            f"babble: a worker process died while writing {out} (out of memory or disk space?); "
            "rerun the same command to resume"
        ) from None
    except (OSError, RuntimeError) as e:  # h5py reports a full disk as either
        raise PipelineError(f"babble: cannot write shards to {out}: {io_reason(e)}") from None
    return entries, rejected, skipped, time.perf_counter() - t0


def run(cfg: Config) -> dict:
    """Run the stage; returns the summary dict (also printed)."""
    from pipeline.data.jsonio import write_text
    from pipeline.kinematics.robot import load_robot

    b = cfg.babble
    out = Path(cfg.paths.babble)
    robot = load_robot(cfg.robot)  # fail fast on robot files before any work
    prepare_output(out)
    with output_lock(out, "babble", lock=out / LOCK):  # inside the shard folder
        remove_own_tmp(out)
        if robot.srdf_text is not None:
            write_text(out / COMPUTED_SRDF, robot.srdf_text)
        entries, rejected, skipped, dt = _write_shards(cfg, out, robot)
    size = sum((out / e.file).stat().st_size for e in entries.values())
    drawn = b.n + rejected
    summary = {
        "samples": b.n,
        "shards": b.shards,
        "skipped_shards": skipped,
        "rejected_collision": rejected,
        "rejection_rate": rejected / drawn,
        "seconds": dt,
        "samples_per_s": b.n / dt,
        "bytes": size,
        "out": str(out),
    }
    print(
        f"babble: {b.n:,} samples in {b.shards} shards ({skipped} already complete) -> {out}\n"
        f"  self-collision rejected {rejected:,} of {drawn:,} drawn ({100 * rejected / drawn:.2f}%)\n"
        f"  {dt:.1f} s, {b.n / dt:,.0f} samples/s, {size / 2**20:,.1f} MiB on disk",
        file=sys.stdout,
    )
    return summary

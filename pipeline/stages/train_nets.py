"""Stage ``train-nets``: forward F, inverse I and B-NAF density D trained jointly
(Algorithm 1). It reads ``train`` without its ``feasibility`` and ``flow`` sections, so a
change to the classifier or the flow (their own stages) does not retrain it.

The step and the per-epoch evaluation live in :mod:`pipeline.models.trainer`; this module
streams the shards, records curves and robot poses, and writes the run directory.

A run is built in ``<run>.incomplete/`` and published as ``<run>/`` only when training
finishes, so a failed or killed retrain leaves the previous run whole (and ``--resume``
continues the interrupted one from its last epoch). Batches stream from the shards,
whose content checksums are verified first; nothing holds the whole data set in memory.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.data.jsonio import write_json
from pipeline.data.staging import (
    MODEL,
    output_lock,
    publish_owned,
    require_free_space,
    require_writable,
    staging_dir,
)
from pipeline.errors import DataError, PipelineError, one_line
from pipeline.models.checkpoint import (
    CHECKPOINT,
    load_checkpoint,
    save_checkpoint,
    save_model,
)
from pipeline.models.trainer import Prefetch, Trainer, build_nets, evaluate_epoch, pick_device
from pipeline.progress import Progress
from pipeline.rundir import NETS_OWNED, check_run_dir, write_marker
from pipeline.training_data import cycle, open_data

RECORDINGS_BYTES = 8 << 20  # train.rrd (meshes once, ~1.5 MB) + train.mcap, with room


def load_validation(
    cfg: Config, nq: int, device
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    from pipeline.data.validation import read_labelled

    path = Path(cfg.paths.validation)
    if not path.is_file():
        print(
            f"train: no validation file at {path}: TPR/TNR on negatives are skipped",
            file=sys.stderr,
        )
        return None, None
    v = read_labelled(path, nq, robot=cfg.robot.name)
    m = min(len(v["x"]), cfg.train.validation_max)
    x = torch.as_tensor(v["x"][:m], dtype=torch.float32, device=device)
    return x, torch.as_tensor(v["label"][:m] == 1, device=device)


def model_blob(nets, cfg: Config, metrics: dict, meta: dict) -> dict:
    """``model.pt``: F, I, D's weights and normalisation, the thresholds rho_x / rho_c, the
    latent size, robot, joints and the run's config (the classifier and the flow are their
    own files beside it: :data:`pipeline.models.checkpoint.PARTS`)."""
    from pipeline.models.nets import to_blob

    return to_blob(nets) | {
        "rho_x": float(metrics["rho_x"]),
        "rho_c": float(metrics["rho_c"]),
        "latent_dim": nets.latent_dim,
        "robot": cfg.robot.name,
        "ee_frame": cfg.robot.ee_frame,
        "joint_names": list(meta["joint_names"]),
        "config": cfg.to_dict(),
    }


def _resume_source(stage: Path, run_dir: Path) -> Path:
    for d in (stage, run_dir):
        if (d / CHECKPOINT).is_file():
            return d / CHECKPOINT
    raise PipelineError(f"--resume: no {CHECKPOINT} in {stage} or {run_dir}")


def run(cfg: Config, before=None, after=None) -> dict:
    """Train; publishes model.pt, checkpoint.pt, config.yaml, metrics.json, curves, recordings.

    Under ``torchrun`` every rank trains on its own shards with averaged gradients and
    rank 0 alone writes; one process otherwise (the default). ``before(run_dir)`` and
    ``after(run_dir)`` (``pipeline train``: the classifier and the flow first, the ONNX
    export last) run on rank 0 with the run's lock held, the other ranks waiting."""
    from pipeline import distributed as dist

    world = dist.from_env()
    run_dir = check_run_dir(Path(cfg.paths.run))
    device = pick_device(cfg.train.device, world.local_rank)
    # rank 0 writes: it holds the run's lock before anything is deleted or written
    with output_lock(run_dir, "train") if world.main else contextlib.nullcontext():
        if before is not None and world.main:
            before(run_dir)
        dist.init(world, device)
        try:
            out = _train(cfg, world, device)
        finally:
            dist.shutdown(world)
        if after is not None and world.main:
            after(run_dir)
        return out


def _rank_shards(manifest: sh.Manifest, world, rows: int) -> list[int] | None:
    """The shards this rank streams (every shard with one process). A rank whose shards
    hold fewer training rows than one batch of ``rows`` refuses in one line (it would
    otherwise wait forever for a batch, and its peers in the all-reduce)."""
    if not world.active:
        return None
    ids = sorted(e.index for e in manifest.shards)
    if len(ids) < world.size:
        raise PipelineError(
            f"{manifest.directory}: {len(ids)} shards for {world.size} ranks: each rank streams "
            "its own shards (babble with --shards >= the number of processes)"
        )
    mine = ids[world.rank :: world.size]
    have = sum(e.rows("train")[1] - e.rows("train")[0] for e in manifest.shards if e.index in mine)
    if have < rows:
        raise PipelineError(
            f"rank {world.rank}: its shards {mine} hold {have} training rows, fewer than one batch "
            f"of {rows} (babble more samples, or fewer shards per rank)"
        )
    return mine


def _restore(cfg: Config, nets, trainer, stage: Path, run_dir: Path) -> tuple[Path, int, list]:
    """Load ``--resume``'s checkpoint into nets and optimisers: (the checkpoint's path,
    start epoch, history)."""
    t = cfg.train
    src = _resume_source(stage, run_dir)
    ck = load_checkpoint(src, nets.spec.to_dict())
    try:
        nets.load_state_dict(ck["state_dict"])
        trainer.opt_fi.load_state_dict(ck["opt_fi"])
        trainer.opt_d.load_state_dict(ck["opt_d"])
        torch.set_rng_state(ck["torch_rng"])
    except (RuntimeError, ValueError, KeyError, TypeError) as e:
        raise DataError(
            f"{src}: checkpoint does not fit these networks ({one_line(e, 160)})"
        ) from None
    try:
        trainer.step_count = int(ck["step"])
        start_epoch = int(ck["epoch"]) + 1
    except (TypeError, ValueError):
        raise DataError(
            f"{src}: checkpoint step/epoch are not integers (start without --resume)"
        ) from None
    if start_epoch >= t.epochs:
        raise PipelineError(
            f"--resume: {src.parent} already holds all {t.epochs} epochs (raise train.epochs to continue)"
        )
    return src, start_epoch, list(ck["history"])


def _train(cfg: Config, world, device: torch.device) -> dict:
    from omegaconf import OmegaConf

    from pipeline import distributed as dist
    from pipeline.kinematics.robot import load_robot
    from pipeline.recording.recorder import NullRecorder, open_recorders

    t = cfg.train
    run_dir = check_run_dir(Path(cfg.paths.run))
    stage = staging_dir(run_dir)
    if world.main:
        require_writable(run_dir)  # publishing writes there: a read-only run fails before training
        require_writable(stage.parent)
    manifest = open_data(cfg, verify=world.main)
    dist.barrier(world)
    mine = _rank_shards(manifest, world, t.batch_size * t.d_batch_factor)
    if device.type == "cpu":
        torch.set_num_threads(t.threads)
    torch.manual_seed(t.seed)
    robot = load_robot(cfg.robot)

    q_tr, x_tr = sh.read_split(manifest, "train", limit=t.eval_samples)
    q_te, x_te = sh.read_split(manifest, "test", limit=t.eval_samples)
    if len(q_te) == 0:
        raise DataError(f"{cfg.paths.babble}: the test split is empty (babble.test_fraction=0?)")
    x_mean, x_std = x_tr.mean(0), x_tr.std(0) + 1e-6
    f32 = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    ev = {"q_train": f32(q_tr), "x_train": f32(x_tr), "q_test": f32(q_te), "x_test": f32(x_te)}
    ev["x_val"], ev["label_val"] = load_validation(cfg, robot.nq, device)

    rows = t.batch_size * t.d_batch_factor
    steps_per_epoch = t.steps_per_epoch or max(1, manifest.count("train") // (rows * world.size))
    nets = build_nets(cfg, manifest.meta, x_mean, x_std, robot.chain)
    if world.main:  # model.pt + checkpoint.pt (Adam's two moments) twice (staged, old) + recordings
        weights = sum(p.numel() * p.element_size() for p in nets.parameters())
        require_free_space(stage.parent, 8 * weights + RECORDINGS_BYTES, "train")
    dist.broadcast_module(world, nets)  # every rank starts from rank 0's weights
    trainer = Trainer(cfg, nets, robot.chain, device, steps_per_epoch * t.epochs, world)
    history: list[dict] = []
    start_epoch = 0
    if cfg.resume:
        src, start_epoch, history = _restore(cfg, nets, trainer, stage, run_dir)
        if world.main and src.parent != stage:
            shutil.rmtree(stage, ignore_errors=True)  # continuing a finished run: build beside it
    elif world.main:
        shutil.rmtree(stage, ignore_errors=True)  # a stale, interrupted build of this run
    dist.barrier(world)
    if world.main:
        stage.mkdir(parents=True, exist_ok=True)
        (stage / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg.to_dict())))
    rec = open_recorders(stage, "train", robot) if world.main else NullRecorder()
    try:
        samples, t0 = _epochs(
            cfg,
            world,
            trainer,
            ev,
            history,
            start_epoch,
            steps_per_epoch,
            (manifest, mine, rows),
            stage,
            rec,
            x_te,
            f32,
        )
    except BaseException:
        rec.abandon()
        raise
    rec.close()
    if not world.main:
        return {"rank": world.rank}
    final = {k: v for k, v in history[-1].items() if not k.startswith("_")}
    final.update(
        {
            "device": str(device),
            "processes": world.size,
            "train_samples_per_s": samples / max(time.perf_counter() - t0, 1e-9),
        }
    )
    write_json(stage / "metrics.json", final)
    write_json(
        stage / "curves.json",
        [{k: v for k, v in h.items() if not k.startswith("_")} for h in history],
    )
    write_marker(stage)
    publish_owned(stage, run_dir, NETS_OWNED)  # the user's files and the other models stay
    return final


def _epochs(
    cfg: Config,
    world,
    trainer,
    ev: dict,
    history: list,
    start_epoch: int,
    steps_per_epoch: int,
    data: tuple,
    out: tuple,
    rec,
    x_te,
    f32,
) -> tuple[int, float]:
    """Algorithm 1's epochs from ``start_epoch``: train, then (rank 0) evaluate, record and
    save each epoch. ``data`` = (manifest, this rank's shards, rows per batch), ``out`` =
    the staging dir. Returns (samples seen, start time)."""
    from pipeline import distributed as dist

    t = cfg.train
    manifest, mine, rows = data
    stage = out
    fixed = x_te[: t.record_poses].astype(np.float64)
    for k, xk in enumerate(fixed):
        rec.target(f"pose{k}", xk)
    for h in history:  # a resumed run's recordings hold the whole history
        _record_epoch(rec, h)
    t0 = time.perf_counter()
    samples = 0
    for epoch in range(start_epoch, t.epochs):
        rng = np.random.default_rng([t.seed, epoch, world.rank])
        batches = cycle(manifest, rows, rng, steps_per_epoch, mine)
        with Progress(
            steps_per_epoch, f"train epoch {epoch + 1}/{t.epochs}", unit="steps", enabled=world.main
        ) as bar:
            for qb, xb in Prefetch(batches):
                losses = trainer.step(f32(qb), f32(xb))
                samples += min(len(qb), t.batch_size) * world.size
                if trainer.step_count % 25 == 0:
                    rate = samples / (time.perf_counter() - t0)
                    rec.scalars(
                        {f"train/{k}": v for k, v in vars(losses).items()}
                        | {
                            "lr/fi": t.lr_fi * trainer.lr_factor(),
                            "lr/d": t.lr_d * trainer.lr_factor(),
                            "throughput/samples_per_s": rate,
                        },
                        trainer.step_count,
                    )
                bar.postfix = f"L_fk {losses.fk_random:.2e} L_d {losses.d:.2f}"
                bar.advance(1)
        if world.main:
            history.append(_end_epoch(cfg, trainer, ev, history, epoch, t0, fixed, f32))
            _record_epoch(rec, history[-1])
            _print_epoch(history[-1])
            _save(stage, cfg, trainer, history, epoch, manifest)
        dist.barrier(world)
    return samples, t0


def _end_epoch(
    cfg: Config, trainer, ev: dict, history: list, epoch: int, t0: float, fixed, f32
) -> dict:
    """The epoch's evaluation (rank 0), with the fixed poses' I(x, 0) for the recordings."""
    nets = trainer.nets
    m = evaluate_epoch(trainer, ev, history[-1] if history else None)
    m.update({"epoch": epoch, "step": trainer.step_count, "seconds": time.perf_counter() - t0})
    with torch.no_grad():
        z0 = torch.zeros(len(fixed), nets.latent_dim, device=ev["x_test"].device)
        m["_poses_q"] = nets.inverse(f32(fixed), z0).cpu().numpy().tolist()
    return m


def _save(stage: Path, cfg: Config, trainer, history: list, epoch: int, manifest) -> None:
    """model.pt and checkpoint.pt of the epoch, atomically, into the staging directory."""
    nets = trainer.nets
    save_model(stage / MODEL, model_blob(nets, cfg, history[-1], manifest.meta))
    save_checkpoint(
        stage / CHECKPOINT,
        {
            "spec": nets.spec.to_dict(),
            "state_dict": nets.state_dict(),
            "opt_fi": trainer.opt_fi.state_dict(),
            "opt_d": trainer.opt_d.state_dict(),
            "step": trainer.step_count,
            "epoch": epoch,
            "history": history,
            "torch_rng": torch.get_rng_state(),
        },
    )


def _record_epoch(rec, m: dict) -> None:
    """Log one epoch's metrics and the robot in I(x, 0)'s configuration for each fixed pose."""
    rec.scalars(
        {k: v for k, v in m.items() if not k.startswith("_") and k not in ("epoch", "step")},
        m["step"],
        epoch=m["epoch"],
    )
    qs = {f"pose{k}": np.array(qk) for k, qk in enumerate(m.get("_poses_q", []))}
    if qs:
        rec.robots(qs, m["epoch"], m["step"])


def _print_epoch(m: dict) -> None:
    val = f"val TPR {m['val/TPR']:.3f} TNR {m['val/TNR']:.3f} | " if "val/TPR" in m else ""
    print(
        f"epoch {m['epoch'] + 1}: test L_q {m['test/L_q']:.4f} L_d {m['test/L_d']:.3f} | {val}"
        f"test TPR {m['test/TPR']:.3f} | I(x,0) median {m['inverse/pos_err_median_mm']:.1f} mm "
        f"{m['inverse/rot_err_median_deg']:.1f} deg | {m['seconds']:.0f} s",
        file=sys.stdout,
        flush=True,
    )

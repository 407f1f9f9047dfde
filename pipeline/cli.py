"""The ``pipeline`` command: Typer only. Each command names its options and calls its
stage: :func:`pipeline.compose.compose` gives the typed :class:`~pipeline.config.Config`
(``conf/`` composed with Hydra, the explicit options on top), then ``stages.X.run(cfg)``.

Every command takes Hydra overrides after its options, e.g.
``pipeline babble --n 1e6 --shards 4 robot=ur5 babble.seed=3``. An explicit option wins
over the profile and the config.
"""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from pipeline.errors import PipelineError, io_reason

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Learned reachability density and one-shot IK: babble -> validate-negatives -> "
    "train -> evaluate -> grasp-demo. Hydra overrides go after the options.",
)


@app.callback()
def _global_options(
    ctx: typer.Context,
    params: Annotated[
        str | None,
        typer.Option(
            "--params",
            help="read the settings from this composed config (DVC's params.yaml, "
            "written by `dvc exp run` or `pipeline params`) instead of composing conf/",
        ),
    ] = None,
) -> None:
    ctx.obj = {"params": Path(params) if params else None}  # read by _stage


TrainedRun = Annotated[
    str | None, typer.Option(help="run directory with model.pt [paths.run]")
]  # --run of every command that reads a trained model

Overrides = Annotated[
    list[str] | None,
    typer.Argument(help="Hydra overrides, e.g. robot=ur5 profile=smoke babble.seed=3"),
]


def _run(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except PipelineError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        typer.echo("interrupted: rerun the same command to resume", err=True)
        raise typer.Exit(130) from None
    except OSError as e:  # the machine, not the code: a full, read-only or failing disk
        if e.errno not in _ENVIRONMENT_ERRNOS:
            raise
        where = f"{e.filename}: " if e.filename else ""
        typer.echo(f"error: {where}{io_reason(e)}", err=True)
        raise typer.Exit(1) from None


_ENVIRONMENT_ERRNOS = {
    errno.ENOSPC,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.EDQUOT,
    errno.EIO,
    errno.EFBIG,
}


def _stage(
    command: str,
    overrides: list[str] | None,
    explicit: Callable[[], dict[str, Any]],
    pose_set: str | None = None,
) -> None:
    """Compose and validate the config (``explicit()`` gives the options that win, parsed
    inside the error handler), then run the command's stage, ``pipeline.stages.<command>``
    (its name with ``_`` for ``-``): ``run(cfg)``; user errors become one line and exit code 2."""

    def go() -> None:
        import importlib

        from typer.main import get_current_context

        from pipeline.compose import compose

        params = (get_current_context().find_root().obj or {}).get("params")
        cfg = compose(overrides, explicit(), pose_set, params)
        importlib.import_module(f"pipeline.stages.{command.replace('-', '_')}").run(cfg)

    _run(go)


def _count(text: str | None, option: str) -> int | None:
    from pipeline.counts import parse_count

    if text is None:
        return None
    n = parse_count(text, option)
    if n <= 0:
        raise PipelineError(f"{option}: must be a positive integer, got {text}")
    return n


@app.command()
def babble(
    overrides: Overrides = None,
    n: Annotated[
        str | None, typer.Option(help="samples in total: 1e8, 100000000, 1_000_000")
    ] = None,
    shards: Annotated[int | None, typer.Option(help="number of shard files")] = None,
    out: Annotated[str | None, typer.Option(help="output directory [paths.babble]")] = None,
    seed: Annotated[int | None, typer.Option(help="random seed")] = None,
    workers: Annotated[int | None, typer.Option(help="local worker processes")] = None,
) -> None:
    """Motor babbling: uniform joint samples, self-collisions discarded, into HDF5 shards."""

    _stage(
        "babble",
        overrides,
        lambda: {
            "babble.n": _count(n, "--n"),
            "babble.shards": shards,
            "babble.seed": seed,
            "babble.workers": workers,
            "paths.babble": out,
        },
    )


SceneFile = Annotated[
    str | None, typer.Option("--scene", help="scene file: YAML (conf/scene/) or MoveIt .scene")
]


@app.command("validate-negatives")
def validate_negatives(
    overrides: Overrides = None,
    n: Annotated[str | None, typer.Option(help="number of poses: 1e5, 100_000")] = None,
    out: Annotated[str | None, typer.Option(help="output HDF5 file [paths.validation]")] = None,
    seed: Annotated[int | None, typer.Option(help="random seed")] = None,
    workers: Annotated[int | None, typer.Option(help="local worker processes")] = None,
    pose_set: Annotated[
        str, typer.Option("--set", help="box (paper), near (the arm), labels (training)")
    ] = "box",
    scene: SceneFile = None,
) -> None:
    """Label random SE(3) poses feasible/infeasible by multi-start numerical IK (with
    --scene: in that scene, contact with it counted)."""

    _stage(
        "validate-negatives",
        overrides,
        lambda: {
            "negatives.n": _count(n, "--n"),
            "negatives.seed": seed,
            "negatives.workers": workers,
            "paths.validation": out,
            "negatives.scene": scene,
        },
        pose_set,
    )


RunDir = Annotated[str | None, typer.Option("--run", help="run directory [paths.run]")]
ShardDir = Annotated[
    str | None, typer.Option("--data", help="babble shard directory [paths.babble]")
]
Resume = Annotated[bool, typer.Option("--resume", help="continue from the run's checkpoint")]
ValidationFile = Annotated[
    str | None, typer.Option("--validation", help="validation file [paths.validation]")
]


@app.command()
def train(
    overrides: Overrides = None,
    data: ShardDir = None,
    validation: ValidationFile = None,
    run: RunDir = None,
    resume: Resume = False,
) -> None:
    """The whole run: the classifier, the flow, then F, I and the B-NAF density D jointly
    (Algorithm 1), then the ONNX graphs; writes RUN/model.pt (what the DAG's train-feasibility,
    train-flow, train-nets and export stages do one by one)."""

    _stage("train", overrides, lambda: _train_options(data, validation, run, resume))


@app.command("train-nets")
def train_nets(
    overrides: Overrides = None,
    data: ShardDir = None,
    validation: ValidationFile = None,
    run: RunDir = None,
    resume: Resume = False,
) -> None:
    """F, I and the B-NAF density D (Algorithm 1) alone: RUN/model.pt, checkpoint, curves,
    recordings; reads train but not train.feasibility or train.flow."""

    _stage("train-nets", overrides, lambda: _train_options(data, validation, run, resume))


@app.command("train-feasibility")
def train_feasibility(overrides: Overrides = None, run: RunDir = None) -> None:
    """The feasibility classifier alone, on paths.labels: RUN/feasibility.pt."""

    _stage("train-feasibility", overrides, lambda: {"paths.run": _path(run)})


@app.command("train-flow")
def train_flow(overrides: Overrides = None, data: ShardDir = None, run: RunDir = None) -> None:
    """The flow p(q | x) alone, on the babbled shards: RUN/flow.pt."""

    _stage("train-flow", overrides, lambda: {"paths.babble": _path(data), "paths.run": _path(run)})


def _train_options(data, validation, run, resume) -> dict:
    return {
        "paths.babble": _path(data),
        "paths.validation": _existing(validation, "--validation"),
        "paths.run": _path(run),
        "resume": True if resume else None,
    }


@app.command()
def evaluate(
    overrides: Overrides = None,
    run: TrainedRun = None,
    validation: Annotated[
        str | None, typer.Option(help="any labelled pose file (docs/data-contract.md)")
    ] = None,
    data: Annotated[str | None, typer.Option(help="babble shard directory [paths.babble]")] = None,
    scene: SceneFile = None,
    scene_set: Annotated[
        str | None, typer.Option(help="poses labelled in --scene (validate-negatives --scene)")
    ] = None,
    scene_labels: Annotated[
        str | None,
        typer.Option(
            help="the scene --scene-set was labelled in, when --scene is another (a cloud of it)"
        ),
    ] = None,
) -> None:
    """Score a trained run: feasibility (by region, vs a sphere), inverse errors and
    refinement, diversity, timing vs multi-start IK; figures and RUN/eval/metrics.json;
    with --scene, feasible() and solve() in that scene on --scene-set (labelled in
    --scene-labels where given: a sensed cloud asked, its true solids labelled)."""

    _stage(
        "evaluate",
        overrides,
        lambda: {
            "paths.run": _path(run),
            "paths.validation": _path(validation),
            "paths.babble": _path(data),
            "evaluate.scene": _path(scene),
            "evaluate.scene_set": _path(scene_set),
            "evaluate.scene_labels": _path(scene_labels),
        },
    )


@app.command()
def export(
    overrides: Overrides = None,
    run: TrainedRun = None,
) -> None:
    """Write RUN/feasibility.onnx and RUN/inverse.onnx (ONNX Runtime, any language); train does too."""

    _stage("export", overrides, lambda: {"paths.run": _path(run)})


@app.command("reach-map")
def reach_map(
    overrides: Overrides = None,
    run: TrainedRun = None,
) -> None:
    """The 3D reachability map: per voxel, the fraction of orientations feasible, checked
    against multi-start IK; writes RUN/reach_map/ (HDF5 grid, PNG slices, rerun recording)."""

    _stage("reach-map", overrides, lambda: {"paths.run": _path(run)})


@app.command("place-base")
def place_base(
    overrides: Overrides = None,
    tasks: Annotated[
        str | None, typer.Option(help="world-frame task poses: .npz/.h5 with (n,4,4) 'poses'")
    ] = None,
    out: Annotated[str | None, typer.Option(help="output directory [RUN/place]")] = None,
    run: TrainedRun = None,
    scene: SceneFile = None,
) -> None:
    """Where should the robot stand? Score every base on the floor grid by the fraction of
    task poses feasible from it, certify the best by solve(); report, heatmap, recording."""

    _stage(
        "place-base",
        overrides,
        lambda: {
            "paths.run": _path(run),
            "place.tasks": _path(tasks),
            "place.out": _path(out),
            "place.scene": _path(scene),
        },
    )


@app.command("path-check")
def path_check(
    overrides: Overrides = None,
    paths: Annotated[
        str | None,
        typer.Option(
            help="tool paths: .npz with 'poses' (T,4,4)/(T,7)/(T,9) or (P,T,...), or .csv"
        ),
    ] = None,
    out: Annotated[str | None, typer.Option(help="output directory [RUN/path]")] = None,
    run: TrainedRun = None,
    scene: SceneFile = None,
) -> None:
    """Can the arm follow these tool paths? A verified joint path per path (no joint moving
    more than path.max_step between waypoints), or its longest prefix and why it breaks;
    report and recording."""

    _stage(
        "path-check",
        overrides,
        lambda: {
            "paths.run": _path(run),
            "path.paths": _path(paths),
            "path.out": _path(out),
            "path.scene": _path(scene),
        },
    )


@app.command("grasp-demo")
def grasp_demo(
    overrides: Overrides = None,
    run: TrainedRun = None,
    candidates: Annotated[
        str | None, typer.Option(help="external grasps: .npz/.h5 with (n,4,4) 'poses'")
    ] = None,
    scene: SceneFile = None,
) -> None:
    """Filter grasp candidates by reachability and solve them one-shot; check against IK."""

    _stage(
        "grasp-demo",
        overrides,
        lambda: {
            "paths.run": _path(run),
            "grasp.candidates": _path(candidates),
            "grasp.scene": _path(scene),
        },
    )


@app.command()
def summary(
    overrides: Overrides = None,
    run: Annotated[str | None, typer.Option(help="run directory [paths.run]")] = None,
) -> None:
    """The headline: RUN/summary.json (at most 20 numbers from eval/ and grasp/), the DAG's
    only DVC metrics."""

    _stage("summary", overrides, lambda: {"paths.run": _path(run)})


@app.command()
def params(
    overrides: Overrides = None,
    out: Annotated[str, typer.Option(help="file to write")] = "params.yaml",
    check: Annotated[
        bool, typer.Option("--check", help="only compare: exit 1 if OUT differs from conf/")
    ] = False,
) -> None:
    """Compose conf/ (with overrides, e.g. profile=smoke) into params.yaml, as `dvc exp run`
    does with DVC's Hydra integration; the DAG's stages read it."""

    from pipeline.compose import write_params

    _run(lambda: write_params(Path(out), overrides, check))


robot_app = typer.Typer(help="Robots: write a robot YAML for a new arm from its URDF.")
app.add_typer(robot_app, name="robot")


@robot_app.command("init")
def robot_init(
    urdf: Annotated[str, typer.Argument(help="the arm's URDF file")],
    ee: Annotated[
        str | None, typer.Option("--ee", help="end-effector frame [the chain's tip]")
    ] = None,
    name: Annotated[str | None, typer.Option(help="robot name [the URDF's file name]")] = None,
    out: Annotated[
        str | None, typer.Option(help="folder to write NAME.yaml/.srdf [conf/robot]")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="replace an existing NAME.yaml")] = False,
) -> None:
    """List the URDF's joints and frames; write conf/robot/NAME.yaml (limits, chain, locked
    joints) and the computed SRDF beside it; print the commands that train the arm."""
    import importlib

    def go() -> None:
        ri = importlib.import_module("pipeline.stages.robot_init")  # as _stage: not babble's dep
        ri.run(urdf, name, ee, Path(out) if out else ri.default_out(), force)

    _run(go)


def _path(p: str | None) -> str | None:
    return p


def _existing(p: str | None, option: str) -> str | None:
    """An input file the user named: it must exist (a stage may skip a missing default)."""
    if p is not None and not Path(p).is_file():
        raise PipelineError(f"{option} {p}: no such file")
    return p


# libgomp (torch's CPU threads) spins ~300k iterations at every barrier by default: beside
# another busy process on the same cores, training fell to 0.16x of its speed alone;
# a bounded spin costs nothing alone and keeps 0.52x (benchmarks/contention.py). Set in
# the command's own environment before torch loads (and inherited by its workers); a
# value the user set wins. Library users are not touched.
OPENMP_DEFAULTS = {"GOMP_SPINCOUNT": "10000"}


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point. Usage errors (an unknown option, ``--shards abc``) are
    one line on stderr and exit code 2, like every other user error."""
    for k, v in OPENMP_DEFAULTS.items():
        os.environ.setdefault(k, v)
    try:
        code = app(args=argv, standalone_mode=False)
    except typer.Abort:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except typer.TyperException as e:  # typer's (vendored click's) usage errors
        ctx = getattr(e, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        msg = e.format_message() if hasattr(e, "format_message") else str(e)
        if msg.strip():  # (no arguments at all: the help was printed, nothing to add)
            typer.echo(f"error: {' '.join(msg.split())}{hint}", err=True)
        sys.exit(getattr(e, "exit_code", 2))
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()

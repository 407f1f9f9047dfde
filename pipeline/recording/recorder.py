"""One small recording interface over rerun (``.rrd``) and MCAP (``.mcap``).

Stages call ``rec.scalars(values, step, epoch)`` for curves (``epoch`` for per-epoch values)
and ``rec.robots({name: q}, epoch, step)`` for the robot configurations of one instant;
each backend turns these into its own format. ``close()`` writes the file; ``abandon()``
drops it (a failed stage). Heavy imports
(rerun, mcap) happen when a recorder is opened, not at import.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np


class Recorder(Protocol):
    def scalars(self, values: dict[str, float], step: int, epoch: int | None = None) -> None: ...

    def target(self, name: str, x: np.ndarray) -> None: ...

    def robots(self, qs: dict[str, np.ndarray], epoch: int, step: int) -> None: ...

    def close(self) -> None: ...

    def abandon(self) -> None: ...


class NullRecorder:
    """Records nothing (ranks other than 0 under torchrun)."""

    def scalars(self, values: dict[str, float], step: int, epoch: int | None = None) -> None: ...

    def target(self, name: str, x: np.ndarray) -> None: ...

    def robots(self, qs: dict[str, np.ndarray], epoch: int, step: int) -> None: ...

    def close(self) -> None: ...

    def abandon(self) -> None: ...


class MultiRecorder:
    """Fans every call out to several recorders; a failure abandons them all."""

    def __init__(self, recorders: list):
        self.recorders = recorders

    def scalars(self, values: dict[str, float], step: int, epoch: int | None = None) -> None:
        for r in self.recorders:
            r.scalars(values, step, epoch)

    def target(self, name: str, x: np.ndarray) -> None:
        for r in self.recorders:
            r.target(name, x)

    def robots(self, qs: dict[str, np.ndarray], epoch: int, step: int) -> None:
        for r in self.recorders:
            r.robots(qs, epoch, step)

    def close(self) -> None:
        try:
            for r in self.recorders:
                r.close()
        except BaseException:
            self.abandon()
            raise

    def abandon(self) -> None:
        for r in self.recorders:
            r.abandon()


def open_recorders(run_dir: Path, stem: str, robot, app: str = "pipeline") -> MultiRecorder:
    """``<run_dir>/<stem>.rrd`` (rerun) and ``<run_dir>/<stem>.mcap`` (Foxglove JSON schemas)."""
    from pipeline.recording.mcap_rec import McapRecorder
    from pipeline.recording.rerun_rec import RerunRecorder

    return MultiRecorder(
        [
            RerunRecorder(Path(run_dir) / f"{stem}.rrd", robot, app),
            McapRecorder(Path(run_dir) / f"{stem}.mcap", robot),
        ]
    )


def link_poses(robot, q: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray, str, np.ndarray]]:
    """Visual geometry placements for one configuration q (nq,): a list of
    (name, R (3,3), p (3,) m, mesh path, mesh scale (3,))."""
    import pinocchio as pin

    model, vmodel = robot.pin_model, robot.visual_model
    data, vdata = model.createData(), pin.GeometryData(vmodel)
    pin.forwardKinematics(model, data, np.asarray(q, dtype=np.float64))
    pin.updateGeometryPlacements(model, data, vmodel, vdata)
    out = []
    for i, g in enumerate(vmodel.geometryObjects):
        M = vdata.oMg[i]
        out.append(
            (
                g.name,
                np.array(M.rotation),
                np.array(M.translation),
                g.meshPath,
                np.array(g.meshScale),
            )
        )
    return out

"""MCAP backend with Foxglove's well-known JSON schemas: link poses as
``foxglove.FrameTransforms`` on ``/tf``, curves as JSON messages on ``/curves/<name>``.
Foxglove opens it directly (rerun reads JSON MCAP messages only as raw data)."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError, io_reason
from pipeline.kinematics.pose import matrix_to_quat
from pipeline.recording.recorder import link_poses

_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "title": "foxglove.FrameTransform",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": _VEC3,
                    "rotation": _QUAT,
                },
            },
        }
    },
}
SCALAR_SCHEMA = {
    "title": "pipeline.Scalar",
    "type": "object",
    "properties": {"step": {"type": "integer"}, "value": {"type": "number"}},
}


class McapRecorder:
    def __init__(self, path: Path, robot):
        from mcap.writer import Writer

        self._robot, self.path = robot, Path(path)
        try:
            self._fh = open(path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise PipelineError(f"{path}: cannot write the recording ({io_reason(e)})") from None
        self.w = Writer(self._fh)
        self.w.start(profile="", library="pipeline")
        self._tf_schema = self.w.register_schema(
            "foxglove.FrameTransforms", "jsonschema", json.dumps(FRAME_TRANSFORMS_SCHEMA).encode()
        )
        self._sc_schema = self.w.register_schema(
            "pipeline.Scalar", "jsonschema", json.dumps(SCALAR_SCHEMA).encode()
        )
        self._tf = self.w.register_channel("/tf", "json", self._tf_schema)
        self._channels: dict[str, int] = {}
        self._t0 = time.time_ns()

    def _t(self, step: int) -> int:
        return self._t0 + int(step) * 1_000_000  # one step = 1 ms on the log timeline

    def scalars(self, values: dict[str, float], step: int, epoch: int | None = None) -> None:
        for name, v in values.items():
            if v is None or not np.isfinite(v):
                continue
            if name not in self._channels:
                self._channels[name] = self.w.register_channel(
                    f"/curves/{name}", "json", self._sc_schema
                )
            t = self._t(step)
            msg = json.dumps({"step": int(step), "value": float(v)}).encode()
            self.w.add_message(self._channels[name], log_time=t, data=msg, publish_time=t)

    def _transforms(self, items: list[tuple[str, np.ndarray, np.ndarray]], t: int) -> None:
        ts = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}
        tfs = []
        for child, R, p in items:
            qx, qy, qz, qw = matrix_to_quat(R[None])[0]
            tfs.append(
                {
                    "timestamp": ts,
                    "parent_frame_id": "world",
                    "child_frame_id": child,
                    "translation": dict(zip("xyz", map(float, p), strict=True)),
                    "rotation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
                }
            )
        self.w.add_message(
            self._tf, log_time=t, data=json.dumps({"transforms": tfs}).encode(), publish_time=t
        )

    def target(self, name: str, x: np.ndarray) -> None:
        from pipeline.kinematics.pose import decode

        R, p = decode(np.asarray(x)[None])
        self._transforms([(f"{name}/target", R[0], p[0])], self._t0)

    def robots(self, qs: dict[str, np.ndarray], epoch: int, step: int) -> None:
        items = [
            (f"{name}/{g}", R, p)
            for name, q in qs.items()
            for g, R, p, _, _ in link_poses(self._robot, q)
        ]
        self._transforms(items, self._t(step))

    def close(self) -> None:
        try:
            self.w.finish()
            self._fh.close()
        except OSError as e:
            self.abandon()
            raise PipelineError(
                f"{self.path}: cannot write the recording ({io_reason(e)})"
            ) from None

    def abandon(self) -> None:
        with contextlib.suppress(OSError):
            self._fh.close()

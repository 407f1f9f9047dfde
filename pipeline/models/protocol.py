"""The model protocol: what each of the three trained models is and offers.

Each model module (:mod:`~pipeline.models.feasibility`, the classifier behind feasible();
:mod:`~pipeline.models.flow`, p(q | x) behind sample_inverse() and solve();
:mod:`~pipeline.models.nets`, the paper's F, I and D) has:

- a spec that *is* its config dataclass (``train.feasibility``, ``train.flow``,
  ``train.nets``): the architecture and the fit settings live in one place, the config;
- ``fit``: trains it (the classifier and the flow here; F, I, D through
  :class:`pipeline.models.trainer.Trainer`, Algorithm 1, streamed by the train stage);
- ``to_blob(model, report) -> dict`` and ``from_blob(blob) -> model``: plain data (tensors,
  numbers, strings) for ``model.pt``, readable with ``weights_only=True``;
- ``model.infer(*inputs)``: inference on float tensors of shape (N, width) for each of
  ``model.input_widths``, checked by :func:`check_inputs` (a wrong input is a ValueError).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, TypeVar

import torch

S = TypeVar("S")


class TrainedModel(Protocol):
    """What :mod:`pipeline.models.api` and the export need of each model."""

    spec: Any
    input_widths: tuple[int, ...]

    def infer(self, *inputs: torch.Tensor) -> torch.Tensor: ...


def check_inputs(model: TrainedModel, inputs: tuple[torch.Tensor, ...]) -> None:
    """One ValueError for inputs ``model.infer`` cannot take: their count, a non-tensor, a
    non-floating dtype, not 2-D, a width other than ``model.input_widths``, differing
    row counts."""
    name = type(model).__name__
    widths = model.input_widths
    if len(inputs) != len(widths):
        raise ValueError(f"{name}.infer takes {len(widths)} input(s), got {len(inputs)}")
    for i, (t, w) in enumerate(zip(inputs, widths, strict=True)):
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise ValueError(
                f"{name}.infer input {i}: expected a floating tensor, got {type(t).__name__}"
            )
        if t.dim() != 2 or t.shape[1] != w:
            raise ValueError(
                f"{name}.infer input {i}: expected shape (N, {w}), got {tuple(t.shape)}"
            )
    if len({t.shape[0] for t in inputs}) > 1:
        raise ValueError(
            f"{name}.infer: inputs have different row counts {[t.shape[0] for t in inputs]}"
        )


def spec_from_dict(cls: type[S], stored: dict) -> S:
    """The spec (config dataclass ``cls``) stored in a blob; keys the dataclass lacks are
    ignored (an older file's), a key the blob lacks is a ``TypeError`` (the config has no
    defaults to fall back on: :func:`pipeline.models.checkpoint.load_model` completes an
    older file's spec from the run config it stores). Values are validated as the config's."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    return cls(**{k: v for k, v in dict(stored).items() if k in names})

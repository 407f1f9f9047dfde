"""Feasibility classifier: is a pose kinematically reachable (limits and self-collision
included)? One forward pass, trained on poses labelled by multi-start IK.

Two facts about a serial arm shape it:

- the reach bound (:func:`pipeline.regions.beyond_reach`) proves most far poses
  infeasible, so the classifier only decides poses within the bound;
- symmetry: joint 1 turns the whole arm about the base z axis, so feasibility is nearly
  invariant to rotating a pose about that axis (except where joint 1's limits bind), and
  the last joint turns the hand about its own axis (likewise). :func:`canonical_features`
  therefore expresses the pose in the frame turned to the wrist point's azimuth: the
  wrist point's radius and height, the last joint's axis and the rotation in that frame,
  with the azimuth kept as (cos, sin) for the joint-1 limit band.

An ensemble of small residual MLPs on these features gives a logit per pose; the decision
is ``within bound and mean logit >= threshold``, the threshold set on held-out labels at
``min_tpr`` recall. Where the classifier is less sure than that recall needs (an arm with
narrow joint limits: more than ``max_false_yes`` of the held-out yes answers wrong), the
yes answers scoring in [threshold, verify_above) are verified by ``solve()``
(:meth:`pipeline.models.api.ReachabilityModel.feasible`); :func:`verify_threshold` sets
``verify_above`` on the same held-out labels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from pipeline.kinematics.pose import COL1, COL2, POS, POSE_DIM
from pipeline.models.mlp import MLP, ensemble_forward, ensemble_stacked
from pipeline.models.protocol import check_inputs, spec_from_dict
from pipeline.models.specs import FeasibilityConfig

N_FEATURES = 21


@dataclass(frozen=True)
class ArmGeometry:
    """The chain constants the features need (from :meth:`Chain.reach_bound` and the last
    joint's axis): ``origin`` (3,) m, first joint's origin in the base frame;
    ``wrist_in_ee`` (3,) m, last joint's origin in the end-effector frame; ``radius`` m,
    the reach bound; ``axis_in_ee`` (3,), the last joint's axis in the end-effector frame;
    ``lift_axis`` (3,) and ``lift`` (lower, upper) m, a prismatic joint 1's axis in the base
    frame and its range (zeros for a revolute joint 1: the bound is a ball, not a capsule).
    A model saved before the capsule bound has no lift and loads as a ball."""

    origin: tuple[float, float, float]
    wrist_in_ee: tuple[float, float, float]
    radius: float
    axis_in_ee: tuple[float, float, float]
    lift_axis: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lift: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_dict(cls, d: dict) -> ArmGeometry:
        """Inverse of ``dataclasses.asdict`` (lists back to tuples), as stored in model.pt."""
        return cls(**{k: tuple(v) if isinstance(v, list | tuple) else v for k, v in d.items()})

    @classmethod
    def from_chain(cls, chain) -> ArmGeometry:
        b = chain.reach_bound()
        axis = chain.ee_R.T @ chain.axis[-1]  # the last joint's axis seen from the EE frame
        floats = lambda v: tuple(map(float, v))  # noqa: E731
        return cls(
            floats(b.origin),
            floats(b.wrist_in_ee),
            float(b.radius),
            floats(axis),
            floats(b.axis),
            floats(b.travel),
        )


def _rotation(x: torch.Tensor, cross: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt of the encoding's two columns: (N,3,3). The third column c1 x c2 is
    one matmul of the outer product with the Levi-Civita tensor ``cross`` (9,3): a handful
    of graph nodes where an indexed cross product is a dozen (inference runs the exported
    graph, :mod:`pipeline.models.inference`)."""
    c1 = _unit(x[:, COL1])
    b = x[:, COL2] - (c1 * x[:, COL2]).sum(1, keepdim=True) * c1
    c2 = _unit(b)
    c3 = (c1[:, :, None] * c2[:, None, :]).reshape(-1, 9) @ cross
    return torch.stack([c1, c2, c3], dim=2)


def _unit(v: torch.Tensor) -> torch.Tensor:
    """Rows (N,3) scaled to unit length (``nn.functional.normalize``'s numbers, fewer nodes)."""
    return v / v.norm(dim=1, keepdim=True).clamp_min(1e-12)


def _levi_civita() -> np.ndarray:
    """(9,3): (a outer b).reshape(9) @ E = a x b."""
    E = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        E[j, k, i], E[k, j, i] = 1.0, -1.0
    return E.reshape(9, 3)


def _turn_basis() -> np.ndarray:
    """(3,9): [cos, sin, 1] @ T, reshaped (3,3), is Rz(-phi) = [[c, s, 0], [-s, c, 0], [0, 0, 1]]."""
    T = np.zeros((3, 3, 3))
    T[0, 0, 0] = T[0, 1, 1] = 1.0  # cos
    T[1, 0, 1], T[1, 1, 0] = 1.0, -1.0  # sin
    T[2, 2, 2] = 1.0  # constant
    return T.reshape(3, 9)


# the features' order in the turned (3,5) block [p, axis, R] flattened by rows: the
# position (column 0), the rotation (columns 2-4, row by row), the axis (column 1)
_ORDER = (0, 5, 10, 2, 3, 4, 7, 8, 9, 12, 13, 14, 1, 6, 11)


def _constants(geo: ArmGeometry, dtype, device) -> dict[str, torch.Tensor]:
    """The features' constant tensors, cached per (geometry, dtype, device): ``arm`` (3,3)
    rows [origin; wrist_in_ee; axis_in_ee], ``lift`` (3,) the lift's axis, ``cross`` (9,3),
    ``turn`` (3,9), ``order``."""
    key = (geo, dtype, str(device))
    c = _CONSTS.get(key)
    if c is None:
        t = lambda a: torch.tensor(np.asarray(a), dtype=dtype, device=device)  # noqa: E731
        c = _CONSTS[key] = {
            "arm": t([geo.origin, geo.wrist_in_ee, geo.axis_in_ee]),
            "lift": t(geo.lift_axis),
            "cross": t(_levi_civita()),
            "turn": t(_turn_basis()),
            "order": torch.tensor(_ORDER, device=device),
        }
    return c


_CONSTS: dict = {}


def canonical_features(x: torch.Tensor, geo: ArmGeometry) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses x (N,9) -> (features (N, N_FEATURES), the wrist's distance from the reach
    bound's centre (N,) m: joint 1's origin, or the segment of a lift).

    Features, in the frame turned about base z to the wrist point's azimuth phi:
    wrist radius, wrist height, wrist distance from joint 1's origin (m); end-effector
    position (3, m); the rotation matrix (9); the last joint's axis (3); cos phi, sin phi;
    the reach margin (bound - the bound centre's distance, m).
    """
    k = _constants(geo, x.dtype, x.device)
    arm = k["arm"]  # rows: origin, wrist_in_ee, axis_in_ee
    R = _rotation(x, k["cross"])
    p = x[:, POS] - arm[0]
    wa = R @ arm[1:].T  # (N,3,2): the wrist offset and the last joint's axis, in base axes
    w = p + wa[:, :, 0]
    dist = w.norm(dim=1, keepdim=True)
    w_xy = w[:, :2]
    r_xy = torch.sqrt((w_xy * w_xy).sum(1, keepdim=True) + 1e-12)
    cs = w_xy / r_xy  # cos phi, sin phi
    turn = cs @ k["turn"][:2] + k["turn"][2]  # (N,9): Rz(-phi), from [cos, sin, 1] @ T
    V = torch.cat([p[:, :, None], wa[:, :, 1:], R], dim=2)  # (N,3,5) [p, axis, R]
    Vt = (turn.reshape(-1, 3, 3) @ V).reshape(-1, 15)[:, k["order"]]
    reach = dist if geo.lift[0] == geo.lift[1] else _capsule_distance(w, k["lift"], geo.lift)
    feats = torch.cat([r_xy, w[:, 2:3], dist, Vt, cs, geo.radius - reach], dim=1)
    return feats, reach[:, 0]


def _capsule_distance(
    w: torch.Tensor, axis: torch.Tensor, travel: tuple[float, float]
) -> torch.Tensor:
    """(N,1) m: the wrist points w (N,3), relative to joint 1's origin, to the nearest point
    of the segment a lift moves that origin along: ``axis`` (3,) unit, ``travel`` (lower,
    upper) m (:class:`~pipeline.kinematics.chain.ReachBound`)."""
    t = (w @ axis[:, None]).clamp(travel[0], travel[1])
    return (w - t * axis).norm(dim=1, keepdim=True)


class FeasibilityNet(nn.Module):
    """An ensemble of residual MLPs on :func:`canonical_features`: ``logit(x)`` (N,).
    Its spec is the ``train.feasibility`` config (members, width, layers; fit settings)."""

    input_widths = (POSE_DIM,)

    def __init__(
        self,
        spec: FeasibilityConfig,
        geo: ArmGeometry,
        mean: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ):
        super().__init__()
        self.spec, self.geo = spec, geo
        self.members = nn.ModuleList(
            MLP(N_FEATURES, 1, spec.width, spec.layers, residual=True) for _ in range(spec.members)
        )
        f32 = lambda a, d: torch.as_tensor(d if a is None else a, dtype=torch.float32)  # noqa: E731
        self.register_buffer("mean", f32(mean, np.zeros(N_FEATURES)))
        self.register_buffer("std", f32(std, np.ones(N_FEATURES)))
        self.register_buffer("threshold", torch.zeros(()))
        # yes answers scoring in [threshold, verify_above) are verified by solve() in
        # feasible() (set by fit() from the held-out labels; +inf: every yes answer)
        self.verify_above = 0.0

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f, dist = canonical_features(x, self.geo)
        return (f - self.mean) / self.std, dist

    def member_logits(self, x: torch.Tensor) -> torch.Tensor:
        """Each member's logit: (N, members)."""
        f, _ = self.features(x)
        return ensemble_forward(self.members, f)[:, :, 0]

    def infer(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The protocol's inference (:mod:`pipeline.models.protocol`): :meth:`logit` of
        checked poses x (N,9)."""
        check_inputs(self, inputs)
        return self.logit(inputs[0])

    def logit(self, x: torch.Tensor) -> torch.Tensor:
        """Ensemble logit (N,), -inf where the reach bound proves the pose infeasible.
        (Inference outside training runs this same definition, exported to ONNX:
        :mod:`pipeline.models.inference`.)"""
        f, dist = self.features(x)
        out = ensemble_stacked(self.members, f)[:, :, 0].mean(0)
        return out.masked_fill(dist > self.geo.radius + 1e-9, -torch.inf)  # (no full tensor)


def fit_normalisation(x: torch.Tensor, geo: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Feature mean and std (N_FEATURES,) over poses x (N,9)."""
    f, _ = canonical_features(x, geo)
    return f.mean(0).numpy(), (f.std(0) + 1e-6).numpy()


def calibrate_threshold(logit: np.ndarray, label: np.ndarray, min_tpr: float) -> float:
    """The largest threshold whose TPR on (logit, label) is >= ``min_tpr``: as strict as
    the recall target allows, so TNR is as high as it can be at that recall."""
    pos = np.sort(np.asarray(logit, np.float64)[np.asarray(label, bool)])
    if len(pos) == 0:
        return 0.0
    k = int(np.floor((1.0 - min_tpr) * len(pos)))
    return float(pos[min(k, len(pos) - 1)])


def verify_threshold(
    logit: np.ndarray, label: np.ndarray, threshold: float, max_false: float
) -> float:
    """The score below which feasible() verifies a yes answer by solve(): the lowest score
    t >= ``threshold`` such that of the held-out poses scoring >= t at most ``max_false``
    are labelled infeasible; ``threshold`` itself where every yes answer meets that (nothing
    is verified), +inf where no t does (every yes answer is). logit, label (N,)."""
    s = np.asarray(logit, np.float64)
    yes = s >= threshold
    if not yes.any():
        return float(threshold)
    order = np.argsort(-s[yes], kind="stable")
    top, wrong = s[yes][order], ~np.asarray(label, bool)[yes][order]
    share = np.cumsum(wrong) / np.arange(1, len(top) + 1)
    # ties: a cut falls between distinct scores only (the last of each run of equal scores)
    last = np.r_[top[1:] != top[:-1], True]
    ok = (share <= max_false) & last
    return float(max(threshold, top[ok].min())) if ok.any() else float("inf")


@dataclass(frozen=True)
class FitReport:
    """What :func:`fit` measured on its held-out calibration split."""

    steps: int
    seconds: float
    threshold: float
    calib_tpr: float
    calib_tnr: float
    calib_n: int
    train_n: int
    babbled_n: int = 0  # babbled poses the threshold's recall also holds on
    babbled_recall: float = float("nan")  # their share at or above the threshold
    labels_threshold: float = float("nan")  # min_tpr recall on the held-out labels alone
    babbled_threshold: float = float("nan")  # min_tpr recall on the babbled poses alone
    verify_above: float = float("nan")  # feasible() verifies yes answers scoring below this
    calib_false_yes: float = float("nan")  # share of the held-out yes answers labelled infeasible
    # share of the held-out poses scoring in [threshold, verify_above)
    calib_verified: float = float("nan")


def fit(
    x: np.ndarray,
    label: np.ndarray,
    geo: ArmGeometry,
    spec: FeasibilityConfig,
    seed: int,
    features: str = "canonical",
    on_step=None,
    x_babbled: np.ndarray | None = None,
) -> tuple[FeasibilityNet, FitReport]:
    """Train the ensemble on labelled poses within the reach bound, x (N,9), label (N,).

    Binary cross-entropy, Adam (``spec.lr``) with a cosine decay over ``spec.steps`` batches
    of ``spec.batch``, every member on the same batches from its own initialisation. The
    last ``spec.calib_fraction`` of the rows (shuffled with ``seed``) is held out to set the
    threshold at ``spec.min_tpr`` recall. ``x_babbled`` (M,9), poses feasible by
    construction (FK of collision-free configurations within the limits), lowers the
    threshold where needed so that the recall holds on them too (off in the shipped config:
    they crowd near singular poses, and the labels miss few hard feasible poses:
    docs/known-gaps.md).
    ``features="raw"`` feeds the plain 9-D encoding (padded) instead, for comparison.
    """
    import time

    steps, batch, lr = spec.steps, spec.batch, spec.lr
    calib_fraction, min_tpr = spec.calib_fraction, spec.min_tpr
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    xt = torch.as_tensor(np.asarray(x), dtype=torch.float32)
    yt = torch.as_tensor(np.asarray(label), dtype=torch.float32)
    perm = torch.randperm(len(xt), generator=g)
    n_cal = max(1, round(calib_fraction * len(xt)))
    cal, tr = perm[:n_cal], perm[n_cal:]
    mean, std = fit_normalisation(xt[tr], geo)
    net = FeasibilityNet(spec, geo, mean, std)
    if features == "raw":
        net.features = _raw_features.__get__(net)  # type: ignore[method-assign]
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.02 + 0.98 * 0.5 * (1 + np.cos(np.pi * min(1.0, i / max(1, steps))))
    )
    x_tr, y_tr = xt[tr], yt[tr]
    t0 = time.perf_counter()
    net.train()
    for i in range(steps):
        idx = torch.randint(len(x_tr), (batch,), generator=g)
        logits = net.member_logits(x_tr[idx])
        loss = nn.functional.binary_cross_entropy_with_logits(
            logits, y_tr[idx, None].expand_as(logits)
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if on_step is not None:
            on_step(i, float(loss.detach()))
    net.eval()
    lc = _logits(net, xt[cal])
    yc = yt[cal].numpy().astype(bool)
    thr_labels = calibrate_threshold(lc, yc, min_tpr)
    lb = (
        _logits(net, torch.as_tensor(np.asarray(x_babbled), dtype=torch.float32))
        if (x_babbled is not None and len(x_babbled))
        else np.zeros(0)
    )
    thr_babbled = (
        calibrate_threshold(lb, np.ones(len(lb), bool), min_tpr) if len(lb) else float("nan")
    )
    thr = float(np.fmin(thr_labels, thr_babbled))  # the lower; the labels' alone without babbled
    net.threshold.fill_(thr)
    pred = lc >= thr
    net.verify_above = verify_threshold(lc, yc, thr, spec.max_false_yes)
    report = FitReport(
        steps=steps,
        seconds=time.perf_counter() - t0,
        threshold=thr,
        calib_tpr=float(pred[yc].mean()) if yc.any() else float("nan"),
        calib_tnr=float((~pred[~yc]).mean()) if (~yc).any() else float("nan"),
        calib_n=int(n_cal),
        train_n=len(tr),
        babbled_n=len(lb),
        babbled_recall=float((lb >= thr).mean()) if len(lb) else float("nan"),
        labels_threshold=thr_labels,
        babbled_threshold=thr_babbled,
        verify_above=net.verify_above,
        calib_false_yes=float((~yc[pred]).mean()) if pred.any() else float("nan"),
        calib_verified=float(((lc >= thr) & (lc < net.verify_above)).mean()),
    )
    return net, report


def _logits(net: FeasibilityNet, x: torch.Tensor) -> np.ndarray:
    """net.logit over poses x (N,9) in blocks of 8192 rows: (N,)."""
    with torch.no_grad():
        return torch.cat([net.logit(x[s : s + 8192]) for s in range(0, len(x), 8192)]).numpy()


def _raw_features(self: FeasibilityNet, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ablation: the plain encoding (9) padded to N_FEATURES, no canonical frame."""
    _, dist = canonical_features(x, self.geo)
    f = torch.cat([x, torch.zeros(len(x), N_FEATURES - 9, dtype=x.dtype)], 1)
    return f, dist


def to_blob(net: FeasibilityNet, report: FitReport) -> dict:
    """Plain data for ``model.pt`` (tensors, numbers, strings only)."""
    return {
        "spec": asdict(net.spec),
        "geo": asdict(net.geo),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "report": asdict(report),
    }


def from_blob(blob: dict) -> FeasibilityNet:
    """Inverse of :func:`to_blob`; a mismatch raises ``TypeError``/``RuntimeError``."""
    geo = ArmGeometry.from_dict(blob["geo"])
    # a file written before the verified band holds no max_false_yes: nothing was verified
    spec = spec_from_dict(FeasibilityConfig, {"max_false_yes": 1.0, **blob["spec"]})
    net = FeasibilityNet(spec, geo)
    net.load_state_dict(blob["state_dict"])
    above = float((blob.get("report") or {}).get("verify_above", float("nan")))
    net.verify_above = float(net.threshold) if np.isnan(above) else above
    return net.eval()

"""``ReachabilityModel``: the public facade for planners, grasp selectors and RL code.

Numpy in, numpy out, batched. Loads a run's self-contained ``model.pt``::

    from pipeline import ReachabilityModel
    m = ReachabilityModel.load("runs/default")
    m.log_density(x)        # (N,9) -> (N,)   log p(x)
    m.feasible(x)           # (N,9) -> (N,)   bool: the classifier's decision (unsure yes verified)
    m.feasibility_score(x)  # (N,9) -> (N,)   the score feasible() thresholds
    m.inverse(x, z=None)    # (N,9) [,(N,K)] -> (N,nq); I(x, z), z=None means z = 0
    m.sample_inverse(x, k)  # (N,9) -> (N,k,nq): k draws of the flow p(q | x) (raw)
    m.refine(q, x, iters=2) # batched Levenberg-Marquardt refinement
    m.solve(x, k=8)         # (N,9) -> Solutions: k refined, verified solutions per pose

Inputs are validated: wrong shapes, NaN/inf, rotation columns that are not orthonormal
raise ``ValueError`` with one clear line.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from pipeline import paths as P
from pipeline import solve as S
from pipeline.data.staging import MODEL
from pipeline.errors import DataError, PipelineError, one_line
from pipeline.ik.lm import levenberg_marquardt, levenberg_marquardt_rt
from pipeline.kinematics.chain import ReachBound
from pipeline.kinematics.pose import as_real_array, decode, validate_poses
from pipeline.models import inference as G
from pipeline.models import roles as R
from pipeline.models.checkpoint import load_run_model
from pipeline.models.flow import candidates_per_round
from pipeline.models.nets import ReachabilityNets
from pipeline.models.nets import from_blob as nets_from_blob
from pipeline.models.roles import CHUNK_ROWS
from pipeline.regions import wrist_distance_rp
from pipeline.scene import Scene

# solve()'s LM iterations per round and rounds: 5 and 3 found 0.979 of the IK-labelled
# feasible poses near TIAGo (0.993-0.998 on the other arms), 10 and 6 found 0.991-1.000; a
# pose stops at its first verified solution, so only the infeasible ones pay the budget
SOLVE_ITERS, SOLVE_ROUNDS = 10, 6
TRUNCATION_DRAWS = 2  # flow draws per kept sample: those outside the joint limits are dropped
# with a scene: candidates per pose and round, and rounds (benchmarks/scene.py measures them)
SCENE_MIN_CANDIDATES, SCENE_ROUNDS = 12, 6
SCENE_CACHE = 8  # scenes whose collision checkers a model keeps
PATH_MAX_STEP = 0.25  # rad: a joint's largest motion between two waypoints (solve_path)
PATH_STARTS = 16  # diverse start branches solve_path tracks at most
MAX_PATH_STARTS = 256
POSE_CHUNK = 4096  # poses per pass where each pose draws from its own stream
MAX_K = 4096  # solutions per pose in solve(): beyond this, a ValueError before any allocation
MAX_OVERSAMPLE = 64
MAX_CANDIDATES = 16_384  # k * oversample: candidates per pose and round
MAX_DRAWS = 1_000_000  # draws per pose in sample_inverse()
MAX_ITERS, MAX_ROUNDS = 1000, 100
MAX_LATENT = 1e3  # |z| beyond this is not a draw from N(0, I): refused


# robot fields added after models were saved, at the values those models were trained with
_ROBOT_FIELDS_BEFORE = {"package_dirs": (), "continuous_range": None, "joint_limits": {}}


class ReachabilityModel:
    def __init__(
        self,
        nets: ReachabilityNets,
        meta: dict,
        device: str | torch.device = "cpu",
    ):
        """The inference graphs (:mod:`pipeline.models.inference`) are exported from these
        modules at first use; the ``.onnx`` files beside a run's model are not read."""
        self.nets = nets.to(device).eval()
        self.meta = meta
        self.device = torch.device(device)
        self.rho_x = float(meta["rho_x"])
        self.rho_c = float(meta["rho_c"])
        self.latent_dim = int(meta["latent_dim"])
        self.robot_name = str(meta["robot"])
        self.joint_names = list(meta["joint_names"])
        self.nq = len(self.joint_names)
        self.classifier = None
        if meta.get("feasibility") is not None:
            from pipeline.models.feasibility import from_blob

            self.classifier = from_blob(meta["feasibility"]).to(device)
            self._threshold = float(self.classifier.threshold)
            self._verify_above = float(self.classifier.verify_above)
        self.flow = None
        if meta.get("flow") is not None:
            from pipeline.models.flow import from_blob as flow_from_blob

            self.flow = flow_from_blob(meta["flow"]).to(device)
        self._scenes: dict[str, S.Verifier] = {}  # scene digest -> its verifier
        self._scene_lock = threading.Lock()
        self._lo = (nets.q_mid - nets.q_half).cpu().numpy().astype(np.float64)
        self._hi = (nets.q_mid + nets.q_half).cpu().numpy().astype(np.float64)

    @classmethod
    def load(
        cls,
        run: str | Path,
        device: str | None = None,
        robot: str | None = None,
        warmup: bool = True,
    ) -> ReachabilityModel:
        """Load ``<run>/model.pt`` (or a path to a ``.pt`` file directly). The file is read
        with ``weights_only=True``: it cannot execute code. ``robot``: the robot the caller
        expects (a model of another robot is one clear line). ``warmup``: build every
        engine the first calls would (:meth:`warmup`), so no call after ``load()`` stalls."""
        path = Path(run)
        if path.is_dir():
            path = path / MODEL
        if not path.is_file():
            raise DataError(f"{path}: no model.pt (train a model with `pipeline train` first)")
        blob = load_run_model(path)
        if robot is not None and str(blob["robot"]) != robot:
            raise DataError(
                f"{path.parent}: model is for robot {blob['robot']!r}, config says {robot!r}"
            )
        try:
            nets = nets_from_blob(blob)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise DataError(
                f"{path}: model weights do not match their spec ({one_line(e)})"
            ) from None
        dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
        try:
            kind = torch.device(dev).type
        except (RuntimeError, TypeError):
            raise DataError(
                f"device {dev!r}: not a torch device (cpu, cuda, cuda:0, ...)"
            ) from None
        if kind == "cuda" and not torch.cuda.is_available():
            raise DataError(f"device {dev!r}: no CUDA device is available (use device='cpu')")
        try:  # the classifier's and the flow's blobs, the thresholds: a crafted file fails here
            model = cls(nets, blob, dev)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            raise DataError(f"{path}: not a usable model ({one_line(e)})") from None
        if warmup:
            model.warmup()
        return model

    def warmup(self) -> float:
        """Build what the first calls would build, and return the seconds it took: the
        robot and its collision checkers, the compiled LM, and on the CPU each graph's
        engines (the executor's program for every row bucket, both ONNX Runtime sessions;
        :meth:`pipeline.models.inference.Runner.warmup`). ``benchmarks/cold_start.py``
        times the first and the second call of every batch size from 1 to 40."""
        import time

        t = time.perf_counter()
        if self.device.type == "cpu":
            for cache in self._graphs.values():
                cache.runner().warmup()
        q = self.robot.sample_q(np.random.default_rng(0), 8)
        x = self.robot.fk(np.vstack([self.robot.reference_q, q]))
        for rows in (1, 3, 9):  # each code path once: one pose, a few, the batched one
            self.feasible(x[:rows])
            self.solve(x[:rows], k=1)
        self.solve(x[:2], k=2)
        return time.perf_counter() - t

    @property
    def config(self) -> dict:
        """The resolved config the model was trained with."""
        return self.meta["config"]

    @cached_property
    def robot(self):
        """The arm (pinocchio model), loaded on first use (refinement, FK checks)."""
        from pipeline.config import RobotConfig
        from pipeline.kinematics.robot import load_robot

        return load_robot(RobotConfig(**{**_ROBOT_FIELDS_BEFORE, **self.config["robot"]}))

    # -- helpers --
    def _x(self, x: object) -> torch.Tensor:
        arr = validate_poses(x)
        return torch.as_tensor(arr, dtype=torch.float32, device=self.device)

    def _z(self, z: object | None, n: int) -> torch.Tensor:
        if z is None:
            return torch.zeros(n, self.latent_dim, device=self.device)
        arr = as_real_array(z, "z", f"(N, {self.latent_dim})")
        if arr.ndim == 1 and self.latent_dim and arr.shape[0] == self.latent_dim:
            arr = np.broadcast_to(arr, (n, self.latent_dim))
        if arr.shape != (n, self.latent_dim):
            raise PipelineError(f"z: expected shape ({n}, {self.latent_dim}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise PipelineError("z: contains NaN or inf")
        if arr.size and np.abs(arr).max() > MAX_LATENT:
            raise PipelineError(
                f"z: values up to {np.abs(arr).max():.3g}; latents are N(0, I) draws (|z| <= {MAX_LATENT:g})"
            )
        return torch.as_tensor(arr, dtype=torch.float32, device=self.device)

    def _chunked(
        self, fn: Callable[..., torch.Tensor], *tensors: torch.Tensor, rows: int = CHUNK_ROWS
    ) -> np.ndarray:
        """``fn`` over row chunks of ``tensors`` (same length), results concatenated as
        float64 numpy: memory stays bounded for any batch size, and an empty batch gives
        an empty result."""
        n = tensors[0].shape[0]
        if 0 < n <= rows:  # one pass: the common case, kept cheap for single queries
            return fn(*tensors).cpu().numpy().astype(np.float64)
        parts = [fn(*(t[s : s + rows] for t in tensors)).cpu().numpy() for s in range(0, n, rows)]
        if not parts:
            with torch.inference_mode():
                probe = fn(*(t[:1].new_zeros((1, *t.shape[1:])) for t in tensors))
            return np.zeros((0, *probe.shape[1:]), dtype=np.float64)
        return np.concatenate(parts).astype(np.float64)

    # -- the API --
    @torch.inference_mode()
    def log_density(self, x: object) -> np.ndarray:
        """log p(x) (N,) of poses x (N,9) (raw units: m and rotation columns)."""
        return self._chunked(self.nets.log_px, self._x(x))

    def feasibility_score(self, x: object) -> np.ndarray:
        """The score (N,) that :meth:`feasible` thresholds: the classifier's logit (-inf
        where the reach bound proves a pose infeasible), or log p(x) for a model trained
        without one (the paper's rule)."""
        return self._classify(validate_poses(x))[0]

    @property
    def feasibility_threshold(self) -> float:
        """The threshold :meth:`feasible` applies to :meth:`feasibility_score`."""
        return self.rho_x if self.classifier is None else self._threshold

    @property
    def verify_threshold(self) -> float:
        """:meth:`feasible` verifies by :meth:`solve` the yes answers scoring in
        [:attr:`feasibility_threshold`, this): equal to the threshold where the classifier
        alone met ``train.feasibility.max_false_yes`` on its held-out labels (nothing is
        verified), +inf where every yes answer is."""
        return self.feasibility_threshold if self.classifier is None else self._verify_above

    def feasible(self, x: object, scene: Scene | None = None) -> np.ndarray:
        """bool (N,): the pose is kinematically feasible by the model (within limits and free
        of self-collision): the classifier's decision, or log p(x) >= rho_x without one.
        A yes scoring under :attr:`verify_threshold` (where the classifier is least sure,
        on arms where more than ``train.feasibility.max_false_yes`` of its held-out yes
        answers were wrong) stands only if ``solve(x, k=1)`` verifies a solution: those
        poses cost a solve, the rest microseconds.

        With ``scene`` (a base-frame :class:`~pipeline.scene.Scene`): True only where
        :meth:`solve` with that scene finds a verified solution that touches nothing in it
        (the certificate ``solve(x, k=1, scene=scene)`` returns). The classifier's "no" and
        a hand that touches the scene at the target are the instant answers; the rest are
        solved (:data:`SCENE_MIN_CANDIDATES` candidates, :data:`SCENE_ROUNDS` rounds): this is
        ``solve(x, k=1, scene=scene).ok[:, 0]``, the same call and the same answer."""
        if scene is not None:
            return self.solve(x, k=1, scene=scene).ok[:, 0]
        xa = validate_poses(x)
        score, yes = self._classify(xa)
        if self.verify_threshold <= self.feasibility_threshold:  # the classifier alone
            return yes
        band = self._unsure(score, yes)
        if band.any():
            yes = yes.copy()
            yes[band] = self._verified(xa[band])
        return yes

    def _verified(self, xa: np.ndarray) -> np.ndarray:
        """bool (N,): ``solve(x, k=1)`` verifies a solution for each validated pose of xa
        (N,9), N >= 1, drawing from streams keyed by each pose: a pose's answer does not
        depend on the batch it comes in."""
        sol = self._solve_per_pose(xa, 1, SOLVE_ITERS, 2, SOLVE_ROUNDS, 0, None)
        return sol.ok[:, 0]

    def _solve_per_pose(
        self,
        xa: np.ndarray,
        k: int,
        iters: int,
        oversample: int,
        rounds: int,
        seed: int,
        scene,
        near: np.ndarray | None = None,
    ) -> S.Solutions:
        """:meth:`_solve` with a stream per pose (keyed by the pose and ``seed``), in chunks
        of :data:`POSE_CHUNK` poses: the answer for a pose is the same alone and in any
        batch, and memory is bounded for any N."""
        parts = [
            self._solve(
                xa[s : s + POSE_CHUNK],
                k,
                iters,
                oversample,
                rounds,
                _PoseStreams(xa[s : s + POSE_CHUNK], seed),
                scene,
                None if near is None else near[s : s + POSE_CHUNK],
            )
            for s in range(0, len(xa), POSE_CHUNK)
        ]
        return parts[0] if len(parts) == 1 else S.Solutions.concat(parts)

    def _unsure(self, score: np.ndarray, yes: np.ndarray) -> np.ndarray:
        """bool (N,): the yes answers :meth:`feasible` verifies (score under
        :attr:`verify_threshold`)."""
        return yes & (score < self.verify_threshold)

    def _classify(self, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Validated poses (N,9) -> (score (N,) float64, decision (N,) bool): the
        feasibility role's answer (:class:`pipeline.models.roles.FeasibilityModel`)."""
        return self._feasibility.classify(xa)

    @cached_property
    def _feasibility(self) -> R.FeasibilityModel:
        """The classifier, or the paper's density rule for a model trained without one."""
        if self.classifier is not None:
            return R.Classifier(self.classifier, self.device)
        return R.DensityRule(self.nets, self.rho_x, self.device)

    @cached_property
    def _sampler(self) -> R.InverseSampler:
        """The flow, or the paper's I(x, z) for a model trained without one."""
        if self.flow is not None:
            return R.FlowSampler(self.flow, self._lo, self._hi, self.device)
        return R.LatentSampler(self.nets, self.rho_c, self.device)

    @property
    def _graphs(self) -> dict[str, G.GraphCache]:
        """The inference graphs (file name -> cache) of the two roles."""
        return {G.FEASIBILITY_GRAPH: self._feasibility.cache, G.INVERSE_GRAPH: self._sampler.cache}

    @torch.inference_mode()
    def inverse(self, x: object, z: object | None = None) -> np.ndarray:
        """Joint solutions q (N,nq) rad for poses x (N,9) and latents z (N,K) (default 0)."""
        xt = self._x(x)
        return self._clip(self._chunked(self.nets.inverse, xt, self._z(z, xt.shape[0])))

    def _clip(self, q: np.ndarray) -> np.ndarray:
        """A bounded inverse net lies inside the limits by construction: clip float32 rounding."""
        return np.clip(q, self._lo, self._hi) if self.nets.spec.nets.bounded else q

    @torch.inference_mode()
    def log_density_xz(self, x: object, z: object) -> np.ndarray:
        """log p(x, z) (N,) for poses x (N,9) and latents z (N,K)."""
        xt = self._x(x)
        return self._chunked(self.nets.log_pxz, xt, self._z(z, xt.shape[0]))

    def sample_inverse(
        self, x: object, k: int, seed: int | None = 0, oversample: int = 4
    ) -> np.ndarray:
        """k diverse solutions per pose: (N,k,nq) rad, unrefined.

        With a flow (the default recipe): k draws of p(q | x) truncated to the joint limits,
        latents z ~ N(0, I) in joint space (``oversample`` unused). Without one
        (``recipe=paper``): draws ``oversample * k`` latents z ~ N(0, I) per pose, keeps
        those with p(x, z) >= rho_c (the most likely first when fewer pass), and maps them through I.
        Works through the poses in chunks, so memory is bounded for any N and k.
        """
        k = _count(k, "k", minimum=1, maximum=MAX_DRAWS)
        oversample = _count(oversample, "oversample", minimum=1, maximum=MAX_OVERSAMPLE)
        xa = validate_poses(x)
        n = len(xa)
        g = _Generators(seed)
        out = np.empty((n, k, self.nq), dtype=np.float64)
        per = max(1, CHUNK_ROWS // (oversample * k))  # poses per chunk
        for s in range(0, n, per):
            out[s : s + per] = self._sample_chunk(xa[s : s + per], int(k), int(oversample), g)
        return self._clip(out)

    def _sample_chunk(
        self, x: np.ndarray, k: int, oversample: int, g, truncate: int = TRUNCATION_DRAWS
    ) -> np.ndarray:
        """k draws per pose of validated poses x (n,9): (n,k,nq) float64, by the sampler
        role (:class:`pipeline.models.roles.InverseSampler`)."""
        return self._sampler.draw(x, k, g, oversample, truncate)

    def refine(self, q: object, x: object, iters: int = 2) -> np.ndarray:
        """Refine joint solutions q (N,nq) towards poses x (N,9) with ``iters`` batched
        Levenberg-Marquardt iterations (adaptive damping, a step kept only if it lowers
        the error, joint limits kept). Returns q (N,nq)."""
        xa, qa = self._pair(q, x)
        iters = _count(iters, "iters", minimum=0, maximum=MAX_ITERS)
        if len(xa) == 0:
            return np.zeros((0, self.nq))
        return np.concatenate(
            [
                self._lm(xa[s : s + CHUNK_ROWS], qa[s : s + CHUNK_ROWS], iters).q
                for s in range(0, len(xa), CHUNK_ROWS)
            ]
        )

    def _pair(self, q: object, x: object) -> tuple[np.ndarray, np.ndarray]:
        xa = validate_poses(x)
        qa = self.robot.check_q(q)
        if len(qa) != len(xa):
            raise PipelineError(f"q has {len(qa)} rows but x has {len(xa)}")
        return xa, qa

    def _lm(self, x: np.ndarray, q: np.ndarray, iters: int):
        return levenberg_marquardt(self._solver, x, q, iters, self._ik.pos_tol, self._ik.rot_tol)

    def solve(
        self,
        x: object,
        k: int = 8,
        iters: int = SOLVE_ITERS,
        oversample: int = 2,
        rounds: int | None = None,
        seed: int | None = 0,
        scene: Scene | None = None,
        near: object | None = None,
    ) -> S.Solutions:
        """k verified joint solutions per pose: x (N,9) -> :class:`~pipeline.solve.Solutions`.

        Draws ``oversample * k`` candidates per pose (at least 4; 16 for an arm without a
        redundant joint: :func:`pipeline.models.flow.candidates_per_round`) from the
        inverse model (the flow; the paper recipe's I(x, z)), refines them all with
        ``iters`` Levenberg-Marquardt
        iterations, verifies them by exact FK (the config's ``ik`` tolerances), joint limits
        and self-collision on the exact meshes, and keeps k per pose: verified ones first,
        smallest error first, skipping near-duplicates (< 0.1 rad apart) while different
        ones remain. Poses left with fewer than k verified solutions draw fresh candidates
        again, up to ``rounds`` draws in all. ``q[:, 0]`` is the best verified solution
        where ``ok[:, 0]``. Poses the reach bound proves unreachable are not attempted.
        Memory is bounded for any N and k.

        ``scene`` (a base-frame :class:`~pipeline.scene.Scene`): every ``ok`` is also free
        of contact between the scene and every link, the hand and the fingers, on the exact
        meshes; poses the classifier rejects, or whose hand alone touches the scene, are not
        attempted (so ``ok`` is what ``feasible(x, scene=scene)`` answers); at least
        :data:`SCENE_MIN_CANDIDATES` candidates per round, and ``rounds`` defaults to
        :data:`SCENE_ROUNDS` (:data:`SOLVE_ROUNDS` without a scene).

        ``near`` (nq,) or (N,nq) rad, within the joint limits: "IK from the current state".
        Each pose's first candidate is ``near`` itself (the rest are the flow's draws), and
        the verified solutions are ranked by their joint-space distance from it, nearest
        first: refined from there, ``q[:, 0]`` is the solution on ``near``'s branch. At
        k = 1 the warm start is refined and verified alone first; only the poses where it
        fails draw from the flow (so a tracking query costs less than a plain one).
        """
        k = _count(k, "k", minimum=1, maximum=MAX_K)
        iters = _count(iters, "iters", minimum=0, maximum=MAX_ITERS)
        oversample = _count(oversample, "oversample", minimum=1, maximum=MAX_OVERSAMPLE)
        self._scene_verifier(scene)  # a bad scene fails before the poses are read
        rounds = (SOLVE_ROUNDS if scene is None else SCENE_ROUNDS) if rounds is None else rounds
        rounds = _count(rounds, "rounds", minimum=1, maximum=MAX_ROUNDS)
        if k * oversample > MAX_CANDIDATES:
            raise PipelineError(
                f"k * oversample = {k * oversample} candidates per pose exceeds the limit {MAX_CANDIDATES}"
            )
        xa = validate_poses(x)
        q_near = None if near is None else self._near(near, len(xa))
        if len(xa) == 0:
            return S.Solutions.empty(0, k, self.nq)
        if q_near is not None and k == 1:  # the warm start alone first: no draw where it holds
            return self._solve_near(xa, iters, oversample, rounds, seed, scene, q_near)
        if scene is not None and seed is not None:  # each pose its own stream (feasible() too)
            return self._solve_per_pose(xa, k, iters, oversample, rounds, int(seed), scene, q_near)
        return self._solve(xa, k, iters, oversample, rounds, _Generators(seed), scene, q_near)

    def solve_path(
        self,
        X: object,
        scene: Scene | None = None,
        max_step: float = PATH_MAX_STEP,
        starts: int = PATH_STARTS,
        check_between: float | None = None,
        seed: int = 0,
    ) -> P.PathResult:
        """A joint path through the tool path X (T, pose) in any accepted pose format (T >= 2)
        -> :class:`~pipeline.paths.PathResult`: ``q`` (T,nq) whose every waypoint is
        verified (FK, limits, self-collision, ``scene`` where given), no joint moving more
        than ``max_step`` rad between waypoints; where none exists, the longest verified
        prefix, ``broken_at`` and the ``reason`` (unreachable, jump or contact).

        The search (:mod:`pipeline.paths`) starts from up to ``starts`` diverse verified
        solutions at the first waypoint, tracks every branch by warm-started LM, repairs
        with solve(near=) and fresh solutions where all fail, and keeps the branch of least
        joint motion. ``check_between`` (rad): also check collisions between waypoints,
        sampled every that much motion of the largest joint."""
        xa = validate_poses(X, name="X")
        if len(xa) < 2:
            raise PipelineError(f"X: a path needs 2 or more waypoints, got {len(xa)}")
        max_step = _positive(max_step, "max_step", np.pi)
        starts = _count(starts, "starts", minimum=1, maximum=MAX_PATH_STARTS)
        if check_between is not None:
            check_between = _positive(check_between, "check_between", max_step)
        verifier = self._scene_verifier(scene)
        steps = self._path_steps(xa, scene, verifier, starts, seed)
        return P.follow(len(xa), self.nq, steps, max_step, starts, check_between)

    def _path_steps(self, xa: np.ndarray, scene, verifier, starts: int, seed: int):
        """The model's side of :func:`pipeline.paths.follow` over the waypoints xa (T,9)."""
        R_t, p_t = decode(xa)

        def first(t: int) -> np.ndarray:
            sol = self.solve(xa[t : t + 1], k=starts, scene=scene, seed=seed)
            return sol.q[0][sol.ok[0]]

        def track(t: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            out = self._track(R_t[t : t + 1], p_t[t : t + 1], q, verifier, group=len(q))
            return out[0], out[1]

        def near(t: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            sol = self.solve(
                np.repeat(xa[t : t + 1], len(q), 0), k=1, scene=scene, seed=seed, near=q
            )
            return sol.q[:, 0], sol.ok[:, 0]

        def alone(t: int) -> bool:
            return bool(self.solve(xa[t : t + 1], k=1, seed=seed).ok[0, 0])

        return P.Steps(first, track, near, alone, verifier.collision_free, scene is not None)

    def _solve_near(self, xa, iters, oversample, rounds, seed, scene, q_near) -> S.Solutions:
        """solve(k=1, near=) of validated poses: each pose refined from its ``near`` alone
        and verified (one batched LM call, one collision check); only the poses where that
        fails go through the rounds, with ``near`` as their first candidate."""
        R_t, p_t = decode(xa)
        q, ok, pe, re = self._track(R_t, p_t, q_near, self._scene_verifier(scene), iters)
        out = S.Solutions(
            q[:, None], ok[:, None], pe[:, None], re[:, None], np.zeros(len(xa), bool)
        )
        rest = np.flatnonzero(~ok)
        if len(rest):
            g = _Generators(seed)
            more = self._solve(xa[rest], 1, iters, oversample, rounds, g, scene, q_near[rest])
            for a in ("q", "ok", "pos_err", "rot_err"):
                getattr(out, a)[rest] = getattr(more, a)
        return out.with_feasible(lambda: self.feasible(xa))

    def _track(self, R_t, p_t, q0, verifier, iters: int = SOLVE_ITERS, group: int = 1):
        """q0 (M,nq) refined towards the targets R_t, p_t (M/group of them) by LM and
        verified: (q (M,nq), ok (M,), pos_err (M,), rot_err (M,))."""
        lm = levenberg_marquardt_rt(
            self._solver, R_t, p_t, q0, iters, self._ik.pos_tol, self._ik.rot_tol, group=group
        )
        ok = self._scored(lm)[1]
        idx = np.flatnonzero(ok)
        ok[idx] = verifier.collision_free(lm.q[idx])
        return lm.q, ok, lm.pos_err, lm.rot_err

    def _near(self, near: object, n: int) -> np.ndarray:
        """``near`` as (n,nq) float64: one configuration for every pose or one per pose,
        finite, within the joint limits; else one line."""
        q = self.robot.check_q(near, "near")
        if len(q) == 1 and n != 1:
            q = np.repeat(q, n, axis=0)
        if len(q) != n:
            raise PipelineError(f"near: {len(q)} configurations for {n} poses (give 1 or {n})")
        if not self.robot.within_limits(q).all():
            raise PipelineError("near: outside the joint limits")
        return q

    def _solve(
        self,
        xa: np.ndarray,
        k: int,
        iters: int,
        oversample: int,
        rounds: int,
        g: _Generators | _PoseStreams,
        scene: Scene | None,
        near: np.ndarray | None = None,
    ) -> S.Solutions:
        """:meth:`solve` of validated poses xa (N,9), N >= 1, with checked counts, drawing
        from the streams ``g``."""
        verifier = self._scene_verifier(scene)
        least = candidates_per_round(self.nq)
        m = max(k * oversample, least if scene is None else max(least, SCENE_MIN_CANDIDATES))
        # in a scene the classifier's no is the instant answer: those poses are not attempted
        decided = None if scene is None else self._classify(xa)[1]
        R_t, p_t = decode(xa)  # once: every round and chunk reuses the targets
        bound = self._reach_bound
        attempt = wrist_distance_rp(R_t, p_t, bound) <= bound.radius + 1e-9
        if decided is not None:  # in a scene: the classifier's yes whose hand is free
            attempt &= decided
            attempt[attempt] = ~verifier.blocked(R_t[attempt], p_t[attempt])
        nq, tol = self.nq, (self._ik.pos_tol, self._ik.rot_tol)

        def draw(rows: np.ndarray, m: int) -> np.ndarray:
            # untruncated: every candidate is refined and verified anyway, and truncating
            # cost 1.3-1.5x the time here without raising success (0.998 either way)
            cand = self._sample_chunk(xa[rows], m, 1, g.rows(rows), truncate=1)
            if near is not None:  # each pose's first candidate: the given configuration
                cand[:, 0] = near[rows]
            return cand.reshape(-1, nq)

        def refine(rows: np.ndarray, cand: np.ndarray, need) -> S.Refined:
            lm = levenberg_marquardt_rt(
                self._solver, R_t[rows], p_t[rows], cand, iters, *tol, group=m, need=need
            )
            score, conv = self._scored(lm)
            if near is not None:  # nearest first: the distance from near ranks the verified
                gap = lm.q.reshape(-1, m, nq) - near[rows][:, None]
                score = np.sqrt((gap * gap).sum(-1)).ravel() + 1e-6 * score
            return S.Refined(lm.q, lm.pos_err, lm.rot_err, score, conv)

        plan = S.Plan(k, m, rounds, max(1, CHUNK_ROWS // (m + k)))
        out = S.solve_rounds(attempt, plan, draw, refine, verifier.collision_free, nq)
        # xa is validate_poses' copy: the caller may change x before reading feasible
        return out.with_feasible((lambda: self.feasible(xa)) if decided is None else decided)

    def _scene_verifier(self, scene: Scene | None) -> S.Verifier:
        """The verifier of solutions: :attr:`_verifier` without a scene, else one that also
        refuses contact with ``scene`` (built once per scene, :data:`SCENE_CACHE` kept)."""
        if scene is None:
            return self._verifier
        if not isinstance(scene, Scene):
            raise PipelineError(f"scene: expected a pipeline.Scene, got {type(scene).__name__}")
        if scene.frame != "base":
            raise PipelineError(
                f"scene {scene.source}: in the world frame; pass scene.in_base(T_world_base), "
                "the robot base's pose in the world (4,4)"
            )
        key = scene.digest()
        with self._scene_lock:
            v = self._scenes.get(key)
            if v is None:
                if len(self._scenes) >= SCENE_CACHE:
                    self._scenes.pop(next(iter(self._scenes)))
                v = self._scenes[key] = self._verifier.with_scene(scene)
            return v

    def _scored(self, lm) -> tuple[np.ndarray, np.ndarray]:
        """Refined candidates (an LM result of M rows) -> (error score (M,): position and
        rotation errors in units of their tolerances, summed; converged and within the joint
        limits (M,) bool)."""
        score = lm.pos_err / self._ik.pos_tol + lm.rot_err / self._ik.rot_tol
        return score, lm.converged & self.robot.within_limits(lm.q)

    @cached_property
    def _reach_bound(self) -> ReachBound:
        """The chain's reach bound: the proof that skips poses."""
        return self.robot.chain.reach_bound()

    @cached_property
    def _ik(self):
        """The ``ik`` section of the model's config (tolerances), typed."""
        from pipeline.config import IKConfig

        return IKConfig(**self.config["ik"])

    @cached_property
    def _verifier(self):
        """Collision checks on up to 2 threads (large batches only: one pose's few
        candidates run on the calling thread)."""
        return S.Verifier(self.robot, threads=2)

    @cached_property
    def _solver(self):
        from pipeline.ik.dls import Solver

        return Solver(self.robot)


def _positive(value: object, name: str, maximum: float) -> float:
    """A finite number in (0, maximum], or one clear ValueError."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise PipelineError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or v <= 0 or v > maximum:
        raise PipelineError(f"{name}: expected a number in (0, {maximum:.4g}], got {value!r}")
    return v


def _count(value: object, name: str, minimum: int, maximum: int | None = None) -> int:
    """An integer argument in [minimum, maximum], or one clear ValueError (with the limit)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise PipelineError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise PipelineError(f"{name}: {value} exceeds the limit {maximum}")
    return int(value)


class _Generators:
    """The random streams of one call, from ``seed``: ``np`` (NumPy, the flow's latents)
    and ``torch`` (I(x, z)'s latents, made on first use: it costs more than a query)."""

    def __init__(self, seed: int | None):
        self.seed = seed
        self.np = _seeded(seed)
        self._torch: torch.Generator | None = None

    def rows(self, rows: np.ndarray) -> _Generators:
        """The streams for a draw of these rows: the call's own, shared in row order."""
        return self

    @property
    def torch(self) -> torch.Generator:
        if self._torch is None:
            self._torch = torch.Generator(device="cpu")
            if self.seed is not None:
                self._torch.manual_seed(int(self.seed))
        return self._torch


class _PoseStreams:
    """One NumPy stream per pose, seeded by the pose's own bytes (and ``seed``, where not 0):
    a pose draws the same latents alone or in any batch, so feasible()'s verified answers,
    and solve()'s in a scene, are the same one pose at a time and batched.
    ``rows(rows).np.standard_normal((len(rows) * d, nq))`` stacks d draws of each row's
    stream, in row order (the flow sampler's layout)."""

    def __init__(self, xa: np.ndarray, seed: int = 0):
        words = np.ascontiguousarray(xa, dtype=np.float64).view(np.uint32)  # (N, 18)
        extra = [] if seed == 0 else [int(seed) & 0xFFFFFFFF, (int(seed) >> 32) & 0xFFFFFFFF, 1]
        self._gens = [np.random.default_rng([*w.tolist(), *extra]) for w in words]

    def rows(self, rows: np.ndarray) -> _PoseStreams:
        view = object.__new__(_PoseStreams)
        view._gens = self._gens[rows] if isinstance(rows, slice) else [self._gens[i] for i in rows]
        return view

    @property
    def np(self) -> _PoseStreams:
        return self

    def standard_normal(self, shape: tuple[int, int]) -> np.ndarray:
        d = shape[0] // len(self._gens)
        return np.concatenate([g.standard_normal((d, shape[1])) for g in self._gens])


_PRISTINE: dict[int, dict] = {}  # seed -> the PCG64 state right after seeding
_PER_THREAD = threading.local()  # each thread's own generator, re-seeded per call


def _seeded(seed: int | None) -> np.random.Generator:
    """``np.random.default_rng(seed)``'s stream, on this thread's generator set to the seed's
    state (seeding anew costs a share of one query: benchmarks/query_ab.py). Each call of the
    facade takes the stream for itself and uses it before returning."""
    if seed is None:
        return np.random.default_rng()
    seed = int(seed)
    state = _PRISTINE.get(seed)
    if state is None:
        if len(_PRISTINE) >= 1024:  # bounded: seeds drawn per call do not grow it
            _PRISTINE.clear()
        state = _PRISTINE[seed] = np.random.PCG64(seed).state
    gen = getattr(_PER_THREAD, "gen", None)
    if gen is None:
        gen = _PER_THREAD.gen = np.random.Generator(np.random.PCG64())
    gen.bit_generator.state = state
    return gen

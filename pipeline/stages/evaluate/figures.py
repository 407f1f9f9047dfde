"""Section 5: the paper's figures (Figs. 2-5, histograms, ROC) and the poses recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline import figures, metrics
from pipeline.config import Config
from pipeline.kinematics import pose as P


def write_figures(out_dir, model, run_dir, x_te, errs, iters, feas, fig4) -> None:
    """Figs. 3-5, the error histograms and the ROC into ``out_dir`` (``errs``:
    :class:`~pipeline.stages.evaluate.inverse.InverseErrors`)."""
    import torch

    if model.latent_dim == 2:
        g = np.linspace(-3, 3, 81)
        Z = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        x0 = np.repeat(x_te[:1], len(Z), 0)
        lp = model.log_density_xz(x0, Z).reshape(81, 81)
        with torch.no_grad():
            gen = torch.Generator().manual_seed(0)
            zc = torch.randn(64, 2, generator=gen).numpy()
        keep = model.log_density_xz(np.repeat(x_te[:1], 64, 0), zc) >= model.rho_c
        chosen = zc[keep][:7] if keep.any() else zc[:7]
        figures.latent_density(
            out_dir / "fig2_latent_density.png",
            g,
            lp,
            chosen,
            model.rho_c,
            f"log p(x, z) for test pose p = {np.round(x_te[0, :3], 3)}",
        )
    curves = read_curves(Path(run_dir))
    if curves:
        figures.training_curves(out_dir / "fig3_training_curves.png", curves)
    figures.xy_feasibility(out_dir / "fig4_xy_density.png", fig4)
    figures.refinement(out_dir / "fig5_refinement.png", [0, *iters], errs.model, errs.random)
    figures.histograms(out_dir / "error_histograms.png", errs.pos * 1e3, errs.rot * 180 / np.pi)
    curves = {
        f"{k} ({name})": feas[name][k]["roc"]
        for name in ("box", "near")
        if name in feas
        for k in ("model", "density_rule", "sphere_baseline")
    }
    figures.roc_curve(out_dir / "roc.png", curves)


CURVE_KEYS = ("epoch", "test/L_z", "test/L_d")  # what Fig. 3 reads of every epoch


def read_curves(run_dir: Path) -> list[dict] | None:
    """train's ``<run>/curves.json`` (a list of per-epoch dicts of numbers), None when the
    run has none; a file that is not such a list is one :class:`DataError` (evaluate
    reads it first, before any work)."""
    from pipeline.data.jsonio import read_json
    from pipeline.errors import DataError

    path = run_dir / "curves.json"
    if not path.is_file():
        return None
    curves = read_json(path, kind=list)
    if not curves:
        raise DataError(f"{path}: holds no epochs")
    for i, c in enumerate(curves):
        if not isinstance(c, dict) or not all(_number(c.get(k)) for k in CURVE_KEYS):
            raise DataError(f"{path}: epoch entry {i} lacks the numbers {', '.join(CURVE_KEYS)}")
    return curves


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


FIG4_TILTS = ((0.0, "top-down"), (45.0, "tilted 45 deg"), (90.0, "horizontal (+x)"))
FIG4_HEIGHTS = (0.2, 0.5)  # m
FIG4_EXTENT = 1.0  # m: x, y in [-1, 1]


def fig4_rotation(tilt_deg: float) -> np.ndarray:
    """The tool pointing down, turned about base y by ``tilt_deg`` towards +x: (3,3)."""
    t = np.radians(-tilt_deg)
    Ry = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    return Ry @ np.diag([1.0, -1.0, -1.0])


def fig4_panels(cfg: Config, model, robot, rng, fine: int = 121) -> list[dict]:
    """Fig. 4's panels: per orientation and height, the classifier's decision and the
    density rule's on a fine x-y grid, and multi-start IK's verdict on a coarse one
    (``evaluate.fig4_grid`` squared), with each model's agreement with IK there."""
    from pipeline.reachmap import ik_feasible

    e = cfg.evaluate
    fx = np.linspace(-FIG4_EXTENT, FIG4_EXTENT, fine)
    half = FIG4_EXTENT / e.fig4_grid  # the coarse grid's cell centres, inside the frame
    cx = np.linspace(-FIG4_EXTENT + half, FIG4_EXTENT - half, e.fig4_grid)
    panels = []
    for z in FIG4_HEIGHTS:
        for tilt, label in FIG4_TILTS:
            R = fig4_rotation(tilt)
            poses = lambda xs, R=R, z=z: P.encode(  # noqa: E731
                np.broadcast_to(R, (len(xs) ** 2, 3, 3)),
                np.c_[
                    np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2),
                    np.full(len(xs) ** 2, z),
                ],
            )
            xf, xc = poses(fx), poses(cx)
            truth = ik_feasible(robot, xc, cfg.ik, e.fig4_restarts, cfg.negatives.max_iters, rng)
            clf_c, dens_c = model.feasible(xc), model.log_density(xc) >= model.rho_x
            panels.append(
                {
                    "name": f"{label}, z={z:.2f}",
                    "title": f"{label}, z = {z:.2f} m",
                    "fine_x": fx,
                    "coarse_x": cx,
                    "classifier": model.feasible(xf).reshape(fine, fine),
                    "density": (model.log_density(xf) >= model.rho_x).reshape(fine, fine),
                    "truth": truth.reshape(len(cx), len(cx)),
                    "n_truth": int(truth.size),
                    "classifier_agreement": float((clf_c == truth).mean()),
                    "density_agreement": float((dens_c == truth).mean()),
                }
            )
    return panels


def write_poses_rrd(
    path: Path, robot, x: np.ndarray, qs: np.ndarray, ok: np.ndarray, scene=None
) -> None:
    """Each target with the robot drawn in each of its verified solutions (solve()), and the
    scene, when given."""
    from pipeline.recording.rerun_rec import poses_recording

    poses_recording(path, robot, x, qs, ok, scene)


def write_arms_figure(path: Path, robot, shown: dict) -> None:
    """Fig. 2 with arms: the first shown pose's k solutions, drawn as link skeletons."""
    import torch

    from pipeline.kinematics.chain import TorchChain

    q, ok = shown["q"][0], shown["ok"][0]
    joints = TorchChain(robot.chain).joint_positions(torch.as_tensor(q)).numpy()
    figures.arms(
        path,
        joints,
        shown["x"][0, :3],
        ok,
        f"solve(x, k={len(q)}): {int(ok.sum())} verified solutions of one test pose "
        f"(mean pairwise distance {metrics.diversity(q[None])['mean_pairwise_rad']:.2f} rad)",
    )


def figures_section(
    cfg: Config, out_dir: Path, model, robot, x_te, errs, feas, conv, shown, rng, scene=None
) -> dict:
    """Section 5: every figure into ``out_dir/figures`` and the k solutions per target
    into ``out_dir/poses.rrd`` (with ``scene`` drawn, when given); returns Fig. 4's
    agreement per panel."""
    e = cfg.evaluate
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    fig4 = fig4_panels(cfg, model, robot, rng)
    write_figures(fig_dir, model, Path(cfg.paths.run), x_te, errs, e.refine_iters, feas, fig4)
    iters = [0, *e.refine_iters]
    figures.convergence(
        fig_dir / "convergence.png",
        iters,
        {name: [c[str(i)] for i in iters] for name, c in conv.items()},
    )
    write_arms_figure(fig_dir / "fig2_solutions.png", robot, shown)
    q, ok = shown["q"], shown["ok"]
    if scene is not None:  # in the scene: its verified solutions (none where it blocks them)
        sol = model.solve(shown["x"], k=q.shape[1], scene=scene)
        q, ok = sol.q, sol.ok
    write_poses_rrd(out_dir / "poses.rrd", robot, shown["x"], q, ok, scene)
    keys = ("classifier_agreement", "density_agreement", "n_truth")
    return {p["name"]: {k: p[k] for k in keys} for p in fig4}

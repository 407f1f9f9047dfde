"""Figures like the paper's, as PNG files (matplotlib, Agg backend, imported lazily)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, dpi: int = 110) -> None:
    """Write ``fig`` to ``path`` and close it; a full or read-only disk is one
    :class:`PipelineError` naming the file."""
    from pipeline.errors import PipelineError, io_reason

    try:
        fig.savefig(path, dpi=dpi)
    except OSError as e:
        raise PipelineError(f"{path}: cannot write the figure ({io_reason(e)})") from None
    finally:
        _plt().close(fig)


def latent_density(
    path: Path, grid: np.ndarray, logp: np.ndarray, chosen: np.ndarray, rho_c: float, title: str
) -> None:
    """Fig. 2: log p(x, z) over a 2-D latent grid (G,G), chosen latents (k,2) marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    im = ax.imshow(
        logp.T, origin="lower", extent=[grid[0], grid[-1], grid[0], grid[-1]], cmap="viridis"
    )
    ax.contour(grid, grid, logp.T, levels=[rho_c], colors="w", linewidths=1)
    ax.scatter(chosen[:, 0], chosen[:, 1], c="r", marker="x", s=50, label="chosen latents")
    ax.set_xlabel("z1")
    ax.set_ylabel("z2")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(im, ax=ax, label="log p(x, z)  (white: rho_c)")
    fig.tight_layout()
    save(fig, path, dpi=110)


def training_curves(path: Path, curves: list[dict]) -> None:
    """Fig. 3: test losses, latent loss, density loss and validation TPR/TNR per epoch."""
    plt = _plt()
    ep = [c["epoch"] + 1 for c in curves]
    fig, axs = plt.subplots(2, 2, figsize=(9, 6))
    for k in ("test/L_q", "test/L_c", "test/L_fwd", "test/L_fk_random"):
        if k in curves[0]:
            axs[0, 0].plot(ep, [c[k] for c in curves], label=k.split("/")[1])
    axs[0, 0].set_yscale("log")
    axs[0, 0].set_title("supervised losses (test)")
    axs[0, 0].legend(fontsize=8)
    axs[0, 1].plot(ep, [c["test/L_z"] for c in curves])
    axs[0, 1].set_title("latent loss L_z (MMD, test)")
    for k in ("val/TPR", "val/TNR", "test/TPR"):
        if k in curves[0]:
            axs[1, 0].plot(ep, [c[k] for c in curves], label=k)
    axs[1, 0].set_ylim(0, 1.02)
    axs[1, 0].set_title("accuracy (previous epoch's rho_x)")
    axs[1, 0].legend(fontsize=8)
    axs[1, 1].plot(ep, [c["test/L_d"] for c in curves])
    axs[1, 1].set_title("density loss L_d (test NLL)")
    for ax in axs.flat:
        ax.set_xlabel("epoch")
    fig.tight_layout()
    save(fig, path, dpi=110)


def refinement(
    path: Path, iters: list[int], model_err: list[np.ndarray], random_err: list[np.ndarray]
) -> None:
    """Fig. 5: position error (mm) after refinement iterations, learned seed vs random seed."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    pos = np.arange(len(iters))
    b1 = ax.boxplot(
        [e * 1e3 for e in model_err],
        positions=pos - 0.18,
        widths=0.3,
        showfliers=False,
        patch_artist=True,
    )
    b2 = ax.boxplot(
        [e * 1e3 for e in random_err],
        positions=pos + 0.18,
        widths=0.3,
        showfliers=False,
        patch_artist=True,
    )
    for b, c in ((b1, "tab:green"), (b2, "tab:gray")):
        for patch in b["boxes"]:
            patch.set_facecolor(c)
    ax.set_yscale("log")
    ax.axhline(1.0, ls="--", c="k", lw=0.8)
    ax.set_xticks(pos, [str(i) for i in iters])
    ax.set_xlabel("refinement iterations")
    ax.set_ylabel("position error (mm, true FK)")
    ax.legend([b1["boxes"][0], b2["boxes"][0]], ["seed: I(x, 0)", "seed: random"], fontsize=8)
    ax.set_title("Refinement (paper Fig. 5); dashed: 1 mm")
    fig.tight_layout()
    save(fig, path, dpi=110)


def histograms(path: Path, pos_mm: np.ndarray, rot_deg: np.ndarray) -> None:
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
    axs[0].hist(pos_mm, bins=60)
    axs[0].set_xlabel("position error of I(x, 0) (mm)")
    axs[1].hist(rot_deg, bins=60)
    axs[1].set_xlabel("rotation error of I(x, 0) (deg)")
    fig.tight_layout()
    save(fig, path, dpi=110)


def roc_curve(path: Path, curves: dict[str, dict]) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.8, 4.5))
    for name, c in curves.items():
        if c["fpr"]:
            ax.plot(c["fpr"], c["tpr"], label=f"{name} (AUC {c['auc']:.3f})")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=110)


def convergence(path: Path, iters: list[int], curves: dict[str, list[float]]) -> None:
    """Fraction converged (1 mm, 0.01 rad) against refinement iterations, one line per seed."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name, ys in curves.items():
        ax.plot(iters, ys, marker="o", label=name)
    ax.set_xlabel("Levenberg-Marquardt iterations")
    ax.set_ylabel("fraction converged")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, path, dpi=110)


def arms(path: Path, joints: np.ndarray, target: np.ndarray, ok: np.ndarray, title: str) -> None:
    """Fig. 2 for a flow: k solutions of one pose drawn as arms. ``joints`` (k, J, 3) m:
    the base, every joint origin and the end effector; ``target`` (3,) m; ``ok`` (k,)."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.6))
    cmap = plt.get_cmap("tab10")
    for ax, (a, b), name in zip(axs, ((0, 2), (0, 1)), ("side (x-z)", "top (x-y)"), strict=True):
        for i, pts in enumerate(joints):
            ax.plot(
                pts[:, a],
                pts[:, b],
                "-o",
                ms=3,
                lw=2,
                color=cmap(i % 10),
                alpha=1.0 if ok[i] else 0.3,
                label=f"solution {i}" + ("" if ok[i] else " (x)"),
            )
        ax.plot(target[a], target[b], "k*", ms=14)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save(fig, path, dpi=110)


def reach_map_slices(path: Path, grid, index: np.ndarray, heights, check: dict) -> None:
    """The reachability index (fraction of orientations feasible) on horizontal slices at
    ``heights`` (m) and on the x-z plane through the base; the IK check in the title."""
    plt = _plt()
    n = len(heights) + 1
    fig, axs = plt.subplots(1, n, figsize=(3.9 * n, 4.4), constrained_layout=True)
    lo = grid.origin
    hi = grid.origin + grid.voxel * (np.array(grid.shape) - 1)
    half = grid.voxel / 2
    ext_xy = [lo[0] - half, hi[0] + half, lo[1] - half, hi[1] + half]
    im = None
    for ax, z in zip(axs[:-1], heights, strict=True):
        k = int(np.clip(round((z - lo[2]) / grid.voxel), 0, grid.shape[2] - 1))
        im = ax.imshow(
            index[:, :, k].T, origin="lower", extent=ext_xy, cmap="viridis", vmin=0, vmax=1
        )
        ax.set_title(f"z = {lo[2] + k * grid.voxel:.2f} m", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    j = int(np.clip(round(-lo[1] / grid.voxel), 0, grid.shape[1] - 1))
    ax = axs[-1]
    im = ax.imshow(
        index[:, j, :].T,
        origin="lower",
        cmap="viridis",
        vmin=0,
        vmax=1,
        extent=[ext_xy[0], ext_xy[1], lo[2] - half, hi[2] + half],
    )
    ax.set_title(f"x-z plane, y = {lo[1] + j * grid.voxel:.2f} m", fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    fig.colorbar(
        im, ax=list(axs), shrink=0.85, label="reachability index (fraction of orientations)"
    )
    title = f"Reachability map: {grid.voxel * 100:.0f} cm voxels, feasible()"
    if check.get("voxels"):
        title += (
            f"; vs {check['restarts']}-restart IK on {check['voxels']} voxels: index error "
            f"mean {check['index_error_mean']:.3f}, p95 {check['index_error_p95']:.3f}"
        )
    fig.suptitle(title, fontsize=11)
    save(fig, path, dpi=110)


def xy_feasibility(path: Path, panels: list[dict]) -> None:
    """Fig. 4, from what the product decides: per orientation (columns) and height (rows),
    the classifier's feasible region (filled), the paper's density rule (dashed outline) and
    multi-start IK's verdict on a coarse grid (dots: feasible, crosses: not), with each
    model's agreement with IK printed in the panel."""
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _plt()
    cols = len({p["title"].split(", z")[0] for p in panels})
    rows = len(panels) // cols
    fig, axs = plt.subplots(
        rows, cols, figsize=(4.6 * cols, 4.5 * rows), constrained_layout=True, squeeze=False
    )
    fill = ListedColormap(["#ffffff", "#9ed89e"])
    for ax, p in zip(axs.ravel(), panels, strict=True):
        fx, cx = p["fine_x"], p["coarse_x"]
        ext = [fx[0], fx[-1], fx[0], fx[-1]]
        ax.imshow(
            p["classifier"].T.astype(float), origin="lower", extent=ext, cmap=fill, vmin=0, vmax=1
        )
        if p["density"].any() and not p["density"].all():
            ax.contour(
                fx,
                fx,
                p["density"].T.astype(float),
                levels=[0.5],
                colors="#c2185b",
                linestyles="--",
                linewidths=1.3,
            )
        gx, gy = np.meshgrid(cx, cx, indexing="ij")
        t = p["truth"]
        ax.scatter(gx[t], gy[t], s=7, c="k", marker="o", linewidths=0)
        ax.scatter(gx[~t], gy[~t], s=7, c="#888888", marker="x", linewidths=0.6)
        ax.set_title(p["title"], fontsize=11)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.text(
            0.02,
            0.02,
            f"agreement with IK ({p['n_truth']} poses)\nclassifier "
            f"{p['classifier_agreement']:.3f}, density rule {p['density_agreement']:.3f}",
            transform=ax.transAxes,
            fontsize=8.5,
            va="bottom",
            bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "#bbbbbb"},
        )
    handles = [
        Patch(facecolor="#9ed89e", edgecolor="#9ed89e", label="classifier: feasible"),
        Line2D([], [], color="#c2185b", ls="--", label="density rule log p(x) >= rho_x"),
        Line2D([], [], color="k", marker="o", ls="", ms=4, label="IK: feasible"),
        Line2D([], [], color="#888888", marker="x", ls="", ms=5, label="IK: infeasible"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=10, frameon=False)
    fig.suptitle(
        "Fig. 4: where the hand can be placed with a fixed orientation (base frame)", fontsize=13
    )
    save(fig, path, dpi=100)


def placement_heatmap(
    path: Path,
    bases: np.ndarray,
    score: np.ndarray,
    pc,
    best: np.ndarray,
    T_tasks: np.ndarray,
    complete: bool,
) -> None:
    """Base placement: the best score over yaw at each floor position (fraction of task poses
    feasible), the task positions and the best certified base with its heading."""
    plt = _plt()
    xs, ys = np.unique(bases[:, 0]), np.unique(bases[:, 1])
    best_xy = score.reshape(len(xs), len(ys), -1).max(-1)
    fig, ax = plt.subplots(figsize=(7.2, 6.0), constrained_layout=True)
    h = pc.step / 2
    im = ax.imshow(
        best_xy.T,
        origin="lower",
        extent=[xs[0] - h, xs[-1] + h, ys[0] - h, ys[-1] + h],
        cmap="viridis",
        vmin=0,
        vmax=1,
    )
    fig.colorbar(im, ax=ax, label="fraction of task poses feasible (best yaw)")
    ax.scatter(
        T_tasks[:, 0, 3],
        T_tasks[:, 1, 3],
        s=10,
        c="w",
        edgecolors="k",
        linewidths=0.4,
        label=f"task poses ({len(T_tasks)})",
    )
    ax.plot(
        best[0],
        best[1],
        marker="*",
        ms=16,
        c="#e53935",
        mec="k",
        ls="",
        label="best base, " + ("certified complete" if complete else "NOT complete"),
    )
    ax.arrow(
        best[0],
        best[1],
        0.18 * np.cos(best[3]),
        0.18 * np.sin(best[3]),
        width=0.012,
        color="#e53935",
        length_includes_head=True,
    )
    ax.set_xlabel("x (m, world)")
    ax.set_ylabel("y (m, world)")
    ax.set_title("Where the robot can stand: best score over base yaw", fontsize=11)
    ax.legend(loc="upper left", fontsize=8.5, framealpha=0.9)
    save(fig, path, dpi=110)

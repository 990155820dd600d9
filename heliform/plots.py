"""Figures of simulated runs (paper Figs. 6-10 / 11-15 / 18), written as PNG files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from heliform_core.scenario import SimResult  # noqa: E402

INPUT_LABELS = ("T [N]", "M_phi [N m]", "M_theta [N m]", "T_T [N]")


def _label(res: SimResult) -> str:
    wind = bool(np.any(np.asarray(res.scenario.wind.knots)[:, 1:] != 0.0))
    return "wind" if wind else "no wind"


def plot_scenario(results: Sequence[SimResult], out_dir: Path) -> list[Path]:
    """Write paths, positions, angles, outputs and inputs (followers) for one or more runs (overlaid)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    first = results[0]
    followers = [h for h, s in zip(first.ids, first.schemes, strict=True) if s != "leader"]
    written: list[Path] = []
    styles = ["-", "--", ":", "-."]

    # Paths: top view (x, y) of every helicopter; 3-D for the cube.
    if len(first.ids) > 3:
        fig = plt.figure(figsize=(8, 6))
        ax = fig.add_subplot(projection="3d")
        for r, ls in zip(results, styles, strict=False):
            for i, hid in enumerate(r.ids):
                ax.plot(r.X[:, i, 0], r.X[:, i, 1], -r.X[:, i, 2], ls, label=f"{hid} ({_label(r)})")
                idx = np.linspace(0, r.X.shape[0] - 1, 6).astype(int)
                ax.scatter(r.X[idx, i, 0], r.X[idx, i, 1], -r.X[idx, i, 2], s=8)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("altitude -z [m]")
        ax.set_title(f"{first.scenario.name}: paths of the centres of mass")
    else:
        fig, ax = plt.subplots(figsize=(8, 5))
        for r, ls in zip(results, styles, strict=False):
            for i, hid in enumerate(r.ids):
                ax.plot(r.X[:, i, 0], r.X[:, i, 1], ls, label=f"{hid} ({_label(r)})")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.invert_yaxis()
        ax.set_title(f"{first.scenario.name}: paths (top view)")
        ax.grid(True)
    ax.legend(fontsize=7, ncol=2)
    written.append(_save(fig, out_dir / "paths.png"))

    def grid_plot(fname: str, title: str, rows: list[tuple[str, object]]) -> None:
        fig, axes = plt.subplots(len(rows), 1, figsize=(8, 2.0 * len(rows)), sharex=True)
        for ax, (ylabel, fn) in zip(np.atleast_1d(axes), rows, strict=True):
            for r, ls in zip(results, styles, strict=False):
                for hid in followers:
                    ax.plot(r.t, fn(r, r.index(hid)), ls, label=f"{hid} ({_label(r)})")  # type: ignore[operator]
            ax.set_ylabel(ylabel)
            ax.grid(True)
        np.atleast_1d(axes)[0].set_title(title)
        np.atleast_1d(axes)[0].legend(fontsize=7, ncol=3)
        np.atleast_1d(axes)[-1].set_xlabel("t [s]")
        written.append(_save(fig, out_dir / fname))

    grid_plot(
        "positions.png",
        "follower CoM position",
        [(lab, (lambda r, i, j=j: r.X[:, i, j])) for j, lab in enumerate(("x [m]", "y [m]", "z [m]"))],
    )
    grid_plot(
        "angles.png",
        "follower attitude",
        [
            (lab, (lambda r, i, j=j: np.degrees(r.X[:, i, 6 + j])))
            for j, lab in enumerate(("roll [deg]", "pitch [deg]", "yaw [deg]"))
        ],
    )
    grid_plot(
        "outputs.png" if len(followers) == 1 else "errors.png",
        "formation outputs" if len(followers) == 1 else "formation errors (actual - desired)",
        [
            (
                f"y{k + 1}" if len(followers) > 1 else first.names[first.index(followers[0])][k],
                (lambda r, i, k=k: r.Y[:, i, k] if len(followers) == 1 else r.E[:, i, k]),
            )
            for k in range(4)
        ],
    )
    grid_plot(
        "inputs.png",
        "follower inputs (applied, after saturation)",
        [(lab, (lambda r, i, j=j: r.U[:, i, j])) for j, lab in enumerate(INPUT_LABELS)],
    )
    return written


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

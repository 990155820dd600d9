"""``heliform formation show``: a formation's desired shape as a picture and a table.

Sources: ``--paper grid|cube`` (the Sec. 5.3 formations), ``--file F`` (a JSON/YAML formation
description, see :mod:`heliform_core.formation_doc`), ``--mission F [--formation NAME]`` (a formation of
a mission file, by default its initial one; ``--all``: every one). Mesh-rule violations print one line
naming the helicopter and the rule and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from heliform_core import paper
from heliform_core.formation_doc import FormationDocError, formation_from_doc
from heliform_core.mesh import Formation, FormationError, topological_order, validate

log = logging.getLogger("heliform.formation")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="heliform formation", description="Inspect formations.")
    sub = p.add_subparsers(dest="command", required=True)
    show = sub.add_parser(
        "show",
        help="draw a formation's desired shape and print its desired positions",
        description=(
            "Validate a formation, print the desired position of every helicopter relative to the "
            "virtual leader (x forward, y right, z down; alt = -z) and optionally draw it (top view, "
            "side view and 3-D; solid arrows: l-alpha links, dashed arrows: l-l links)."
        ),
    )
    src = show.add_mutually_exclusive_group(required=True)
    src.add_argument("--paper", choices=("grid", "cube"), help="the paper's Sec. 5.3 planar grid or cube")
    src.add_argument("--file", type=Path, help="a JSON or YAML formation description (see README)")
    src.add_argument("--mission", type=Path, help="a mission file (its initial formation or --formation)")
    which = show.add_mutually_exclusive_group()
    which.add_argument(
        "--formation", help="name of the formation inside --mission (default: its initial one)"
    )
    which.add_argument(
        "--all",
        action="store_true",
        help="every formation of --mission, in the file's order (with --out X.png: X-<name>.png each)",
    )
    show.add_argument("--out", type=Path, help="write the picture to this PNG file")
    show.add_argument("--yaw", type=float, default=0.0, help="virtual-leader heading [deg] (default 0)")
    return p


def load_formations(args: argparse.Namespace) -> list[Formation]:
    """The formations the arguments name: one, or with ``--all`` every formation of ``--mission``.
    Raises FormationDocError/ValueError with a one-line message."""
    if not args.all:
        return [load_formation(args)]
    if not args.mission:
        raise ValueError("--all shows every formation of --mission (give --mission FILE)")
    from mission.load import load_file
    from mission.scenario import to_formation

    mission = load_file(args.mission)  # read and checked once, not once per formation
    return [to_formation(spec, mission.min_separation_m) for spec in mission.formations]


def load_formation(args: argparse.Namespace) -> Formation:
    """The formation the arguments name. Raises FormationDocError/ValueError with a one-line message."""
    if args.formation is not None and not args.mission:
        raise ValueError("--formation names a formation of --mission (give --mission FILE)")
    if args.paper:
        grid, cube = paper.cube_positions()
        return paper.formation_from_positions(args.paper, grid if args.paper == "grid" else cube)
    if args.mission:
        return mission_formation(args.mission, args.formation)
    path: Path = args.file
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    doc: Any
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None
    try:
        return formation_from_doc(doc)
    except FormationDocError as exc:  # its message names the key already
        raise ValueError(f"{path}: {exc}") from None


def mission_formation(path: Path, name: str | None) -> Formation:
    """Formation ``name`` of the mission file at ``path`` (its initial formation when None), helicopters
    named by sysid. Raises ValueError (a :class:`mission.model.MissionError` lists the file's problems)."""
    from mission.load import load_file
    from mission.model import UnknownFormation
    from mission.scenario import to_formation

    mission = load_file(path)
    chosen = mission.initial_formation if name is None else name
    try:
        spec = mission.formation(chosen)
    except UnknownFormation as exc:
        raise ValueError(f"{path}: {exc}") from None
    return to_formation(spec, mission.min_separation_m)


def table(formation: Formation, shape: dict[str, np.ndarray]) -> str:
    lines = [
        f"formation {formation.name}: {len(formation.slots)} helicopters, "
        f"min separation {formation.min_separation_m:g} m",
        "",
        f"{'heli':<6}{'scheme':<9}{'leaders':<9}{'parameters':<36}"
        f"{'x [m]':>8}{'y [m]':>8}{'z [m]':>8}{'alt':>7}",
    ]
    for hid in topological_order(formation):
        s = formation.slot(hid)
        a, b, c, psi = s.params
        if s.scheme == "leader":
            par = f"dx={a:g} dy={b:g} dz={c:g} psi={psi:g}"
        elif s.scheme == "l-alpha":
            par = f"l={a:.3g} alpha={math.degrees(b):.4g}° z={c:.3g} psi={psi:g}"
        else:
            par = f"l1={a:.3g} l2={b:.3g} beta={math.degrees(c):.4g}° psi={psi:g}"
        x, y, z = (round(float(v), 6) + 0.0 for v in shape[hid])  # no "-0.00" from a rounding residue
        lines.append(
            f"{hid:<6}{s.scheme:<9}{','.join(s.leaders) or '-':<9}{par:<36}"
            f"{x:>8.2f}{y:>8.2f}{z:>8.2f}{-z + 0.0:>7.2f}"
        )
    return "\n".join(lines)


def draw(formation: Formation, shape: dict[str, np.ndarray], out: Path) -> Path:
    """Top view, side view and 3-D view with leader -> follower links; written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"l-alpha": ("tab:blue", "-"), "l-l": ("tab:orange", "--")}
    fig = plt.figure(figsize=(15, 5))
    top = fig.add_subplot(1, 3, 1)
    side = fig.add_subplot(1, 3, 2)
    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    # top view: y (right) horizontal, x (forward) up; side view: x horizontal, altitude up
    views = [
        (top, lambda p: (p[1], p[0]), "y (right) [m]", "x (forward) [m]", "top view"),
        (side, lambda p: (p[0], -p[2]), "x (forward) [m]", "altitude -z [m]", "side view (from the right)"),
    ]
    for ax, proj, xl, yl, title in views:
        for s in formation.slots:
            if s.scheme == "leader":
                continue
            color, ls = styles[s.scheme]
            for lead in s.leaders:
                x0, y0 = proj(shape[lead])
                x1, y1 = proj(shape[s.helicopter])
                ax.annotate(
                    "",
                    xy=(x1, y1),
                    xytext=(x0, y0),
                    arrowprops=dict(
                        arrowstyle="-|>", color=color, linestyle=ls, shrinkA=6, shrinkB=6, lw=1.4
                    ),
                )
        stacked: dict[tuple[float, float], list[str]] = {}
        for s in sorted(formation.slots, key=lambda s: s.scheme == "leader"):  # leaders drawn on top
            x, y = proj(shape[s.helicopter])
            marker = "*" if s.scheme == "leader" else "o"
            color = "black" if s.scheme == "leader" else "tab:green"
            ax.plot(x, y, marker, color=color, ms=14 if marker == "*" else 8, zorder=3)
            stacked.setdefault((round(float(x), 3), round(float(y), 3)), []).append(s.helicopter)
        for (x, y), names in stacked.items():  # helicopters hidden behind each other share one label
            ax.annotate(",".join(names), (x, y), textcoords="offset points", xytext=(6, 6), fontsize=11)
        ax.plot(*proj(np.zeros(3)), "+", color="grey", ms=14)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.4)
        ax.margins(0.2)
    for s in formation.slots:
        if s.scheme == "leader":
            continue
        color, ls = styles[s.scheme]
        for lead in s.leaders:
            a, b = shape[lead], shape[s.helicopter]
            ax3.plot([a[0], b[0]], [a[1], b[1]], [-a[2], -b[2]], color=color, linestyle=ls)
    for s in formation.slots:
        p = shape[s.helicopter]
        ax3.scatter([p[0]], [p[1]], [-p[2]], color="black" if s.scheme == "leader" else "tab:green", s=40)
        ax3.text(p[0], p[1], -p[2], f" {s.helicopter}")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("alt [m]")
    ax3.set_title("3-D")
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], marker="*", color="black", ls="", ms=10, label="leader (tracks the virtual leader +)"),
        Line2D([], [], color="tab:blue", ls="-", label="l-alpha link (leader -> follower)"),
        Line2D([], [], color="tab:orange", ls="--", label="l-l link (each leader -> follower)"),
    ]
    top.legend(handles=handles, fontsize=8, loc="best")
    fig.suptitle(f"formation {formation.name}: desired shape")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def show(args: argparse.Namespace) -> int:
    shown: list[tuple[Formation, dict[str, np.ndarray]]] = []
    try:
        for formation in load_formations(args):
            try:
                shape = validate(formation) if args.yaw == 0.0 else _yawed(formation, args.yaw)
            except FormationError as exc:
                named = f"formation {formation.name}: " if args.all else ""
                print(f"heliform formation: invalid formation: {named}{exc}", file=sys.stderr)
                return 2
            shown.append((formation, shape))
    except FormationError as exc:  # (a ValueError too) raised while a formation is built
        print(f"heliform formation: invalid formation: {exc}", file=sys.stderr)
        return 2
    except (FormationDocError, ValueError) as exc:
        print(f"heliform formation: {exc}", file=sys.stderr)
        return 2
    print("\n\n".join(table(f, shape) for f, shape in shown))
    if args.out:
        for formation, shape in shown:
            out = (
                args.out.with_name(f"{args.out.stem}-{formation.name}{args.out.suffix}")
                if args.all
                else args.out
            )
            log.info("wrote %s", draw(formation, shape, out))
    return 0


def _yawed(formation: Formation, yaw_deg: float) -> dict[str, np.ndarray]:
    from heliform_core.mesh import formation_shape

    return formation_shape(formation, math.radians(yaw_deg))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.command == "show":
        return show(args)
    parser.error(f"unknown command {args.command}")  # pragma: no cover
    return 2

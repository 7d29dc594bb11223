"""Figures of the paper (matplotlib, written as PNG).

Each function checks its folder before it computes anything and writes each
file through a temporary file and a rename (``stage_twin.files``)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from ..controllers.registry import entry
from ..files import atomic_path, check_output_dir, check_writable_target, write_json

__all__ = ["draw_angles", "draw_fig4", "draw_fig6", "draw_tour", "plot_move", "write_fig7"]

_SHOWN = {"m": ("mm", 1e3), "rad": ("deg", 180 / math.pi)}
"""How a status signal of each unit is drawn: label and factor from SI."""


def save_png(fig, path: Path, dpi: int) -> Path:
    """``fig.savefig`` to ``path`` atomically (PNG, ``files.atomic_path``); closes the figure."""
    plt = _pyplot()
    try:
        with atomic_path(path, "figure") as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return path


def _folder(out_dir: Path, *names: str) -> Path:
    """Create ``out_dir`` and check it and the files ``names`` in it, before any work."""
    return check_output_dir(out_dir, "figure folder", allow_symlink=False, targets=names)


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_move(result, path: Path, title: str = "") -> Path:
    """Fig. 7-style panels of one move: x-y path with the sliding line, x, y,
    theta, s1-s3, u1, u2 and the active step against time."""
    check_output_dir(path.parent, "figure folder", allow_symlink=False)
    check_writable_target(path, "figure")
    plt = _pyplot()
    s = result.samples
    t = s["t"]
    target = result.config.target
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    a = ax[0, 0]
    a.plot(s["x"] * 1e3, s["y"] * 1e3, lw=1.2, label="path of O")
    span = np.array([s["x"].min(), s["x"].max()]) * 1e3
    slope = result.controller_info.get("slope_a")
    if slope is not None:  # a controller with a sliding line (Eq. 24)
        a.plot(
            span,
            slope * (span - target.x * 1e3) + target.y * 1e3,
            "k--",
            lw=0.8,
            label=f"sliding line, a = {slope:.4f}",
        )
    a.plot(target.x * 1e3, target.y * 1e3, "r*", ms=12, label="target")
    a.set(xlabel="x_O (mm)", ylabel="y_O (mm)", title="trace of O")
    a.legend(fontsize=8)
    a.set_aspect("equal", adjustable="datalim")
    ax[0, 1].plot(t, s["x"] * 1e3, label="x_O (mm)")
    ax[0, 1].plot(t, s["y"] * 1e3, label="y_O (mm)")
    ax[0, 1].plot(t, np.degrees(s["theta"]), label="theta (deg)")
    ax[0, 1].set(xlabel="t (s)", title="state")
    ax[0, 1].legend(fontsize=8)
    ax[0, 2].plot(t, s["u1"] * 1e3, label="u1 (mm/s)")
    ax[0, 2].plot(t, s["u2"] * 1e3, label="u2 (mm/s)")
    ax[0, 2].set(xlabel="t (s)", title="inputs")
    ax[0, 2].legend(fontsize=8)
    status = entry(result.config.controller).status_type
    for name, unit in status.UNITS.items():
        if unit in _SHOWN:
            label, scale = _SHOWN[unit]
            ax[1, 0].plot(t, s[f"ctl_{name}"] * scale, label=f"{name} ({label})")
    ax[1, 0].set(xlabel="t (s)", title=f"{result.config.controller} status signals")
    ax[1, 0].legend(fontsize=8)
    err = np.abs(
        np.vstack(
            [
                (target.x - s["x"]) * 1e6,
                (target.y - s["y"]) * 1e6,
                np.degrees(target.theta - s["theta"]) * 1e3,
            ]
        )
    )
    for row, lab in zip(err, ("|e_x| (um)", "|e_y| (um)", "|e_theta| (mdeg)")):
        ax[1, 1].semilogy(t, np.maximum(row, 1e-6), label=lab)
    ax[1, 1].set(xlabel="t (s)", title="tracking errors")
    ax[1, 1].legend(fontsize=8)
    ax[1, 2].step(t, s["phase"], where="post")
    ax[1, 2].set(
        xlabel="t (s)",
        ylabel="phase",
        yticks=list(status.PHASES),
        yticklabels=list(status.PHASES.values()),
        title="controller phase",
    )
    fig.suptitle(title or f"{result.config.plant} plant, {result.config.model} model: {result.reason}")
    fig.tight_layout()
    return save_png(fig, path, dpi=110)


def write_fig7(result, out_dir: Path, stem: str = "fig7") -> list[Path]:
    """Fig. 7 of one kinematic run (``study.experiments.run_fig7``): panels ``<stem>.png``
    and the summary ``<stem>.json``."""
    who = (
        "three-step sliding mode" if result.config.controller == "sliding_mode" else result.config.controller
    )
    _folder(out_dir, f"{stem}.png", f"{stem}.json")
    png = plot_move(
        result, out_dir / f"{stem}.png", f"Fig. 7: kinematic simulation, paper model, {who}: {result.reason}"
    )
    js = write_json(out_dir / f"{stem}.json", result.summary())
    return [png, js]


def draw_fig6(out_dir: Path, half_span_mm: float = 20.0, n: int = 81) -> list[Path]:
    """Fig. 6: contours of J_c = ydot_O / xdot_O under thetadot = 0 (Eq. 22)
    over x_O, y_O at theta = 0 and 10 deg, for the paper's and the physical model."""
    from ..geometry import Pose
    from ..kinematics import MODEL_NAMES, jc, make_model

    _folder(out_dir, "fig6.png")
    plt = _pyplot()
    grid = np.linspace(-half_span_mm, half_span_mm, n)
    fig, ax = plt.subplots(2, 2, figsize=(11, 10))
    for i, name in enumerate(MODEL_NAMES):
        model = make_model(name)
        for j, deg in enumerate((0.0, 10.0)):
            z = np.array(
                [[jc(model, Pose(x * 1e-3, y * 1e-3, math.radians(deg))) for x in grid] for y in grid]
            )
            a = ax[i, j]
            cs = a.contour(grid, grid, np.clip(z, -3, 3), levels=np.linspace(-2, 0, 21))
            a.clabel(cs, fontsize=7)
            a.set(title=f"{name} model, theta = {deg:g} deg", xlabel="x_O (mm)", ylabel="y_O (mm)")
            a.set_aspect("equal")
    fig.suptitle("Fig. 6: J_c under thetadot = 0 (Eq. 22)")
    fig.tight_layout()
    return [save_png(fig, out_dir / "fig6.png", dpi=100)]


def draw_fig4(out_dir: Path) -> list[Path]:
    """Fig. 4: the centre of rotation of the stage turned by hand with the PZTs
    at home, in coordinates centred on M: the circle of diameter PQ, the paper's
    CoR A (bisector of angle SMT) and T = P + Q - O, the centre about which the
    twin turns (``tests/test_twin.py``), for theta in [-28.5, 28.5] deg."""
    from ..geometry import Pose, points_of_pose
    from ..params import GEOMETRY as g

    _folder(out_dir, "fig4.png")
    plt = _pyplot()
    pq = math.hypot(g.d_x, g.d_y)
    thetas = np.radians(np.linspace(-28.5, 28.5, 115))
    a_list, t_list = [], []
    for th in thetas:
        alpha = math.pi / 4 - th  # tips at home: theta + alpha = 45 deg
        x_pb = pq * math.cos(alpha)
        pose = Pose(g.d_x + x_pb * math.cos(th), x_pb * math.sin(th), th)  # Table I with y_P = 0
        p = points_of_pose(pose)
        a_list.append(p["A"] - p["M"])
        t_list.append(p["T"] - p["M"])
    a_pts, t_pts = np.array(a_list) * 1e3, np.array(t_list) * 1e3
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    phi = np.linspace(0, 2 * np.pi, 361)
    ax.plot(pq / 2 * 1e3 * np.cos(phi), pq / 2 * 1e3 * np.sin(phi), "r:", label="circle of diameter PQ")
    ax.plot(*a_pts.T, "b-", lw=2, label="A, paper's CoR (bisector of SMT)")
    ax.plot(*t_pts.T, "g--", lw=2, label="T = P + Q - O (twin, tips locked)")
    ax.set(xlabel="x - x_M (mm)", ylabel="y - y_M (mm)", title="Fig. 4: CoR, theta in [-28.5, 28.5] deg")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    return [save_png(fig, out_dir / "fig4.png", dpi=100)]


_LIMIT_LABELS = {
    "x_q": "PZT1 x_Q (stroke)",
    "y_p": "PZT2 y_P (stroke)",
    "x_pb": "carriage x_P^B (guide)",
    "y_qb": "carriage y_Q^B (guide)",
    "fiber": "y_Q^B, fiber sensor (ADC saturation)",
}


def draw_angles(runs, path: Path) -> Path:
    """The angle study (``study.angles``): left, the angle reached against the
    target angle per controller (filled: reached, hollow: the largest |theta|
    of a run that was not) beside the paper's +-10 deg and the +-28.5 deg
    turned by hand; right, each range's nearest approach along the run [mm]
    against the target angle (solid: the first controller of ``runs`` that
    plans with the fiber range, else the first; dashed: the smallest over the
    ranges for each other controller), with the loop's stop margin."""
    plt = _pyplot()
    controllers = list(dict.fromkeys(a.controller for a in runs))
    main = "shooting_path" if "shooting_path" in controllers else controllers[0]
    fig, ax = plt.subplots(1, 2, figsize=(14, 5.8))
    a = ax[0]
    a.axvspan(-10, 10, color="0.9", label="paper under control (+-10 deg)")
    for side in (-28.5, 28.5):
        a.axvline(side, color="0.4", ls="--", lw=1, label="turned by hand (+-28.5 deg)" if side > 0 else None)
    lims = [min(a_.target_deg for a_ in runs) - 2, max(a_.target_deg for a_ in runs) + 2]
    a.plot(lims, lims, color="0.6", lw=0.8)
    styles = zip(controllers, "os^", ("tab:blue", "tab:red", "tab:green"), (9, 4, 4), (2, 3, 3))
    for c, marker, color, size, z in styles:
        mine = [r for r in runs if r.controller == c]
        ok = [r for r in mine if r.reached]
        bad = [r for r in mine if not r.reached]
        style = {"ms": size, "zorder": z, "color": color}
        a.plot([r.target_deg for r in ok], [r.final_deg for r in ok], marker, label=f"{c}: reached", **style)
        a.plot(
            [r.target_deg for r in bad],
            [r.extreme_deg for r in bad],
            marker,
            mfc="none",
            label=f"{c}: not reached (largest |theta| of the run)",
            **style,
        )
    a.set(xlabel="target theta (deg), target [0, 0, theta] from home", ylabel="theta reached (deg)")
    a.set_title("Angle reached on the twin")
    a.legend(fontsize=7, loc="upper left")
    a.grid(alpha=0.3)
    b = ax[1]
    mine = [r for r in runs if r.controller == main]
    deg = [r.target_deg for r in mine]
    for k, label in _LIMIT_LABELS.items():
        b.plot(deg, [r.nearest_mm[k] for r in mine], "-o", ms=3, label=f"{main}: {label}")
    for c in controllers:
        if c != main:
            other = [r for r in runs if r.controller == c]
            b.plot(
                [r.target_deg for r in other],
                [min(r.nearest_mm.values()) for r in other],
                "k--x",
                lw=1,
                label=f"{c}: nearest of all ranges",
            )
    b.axhline(0.0, color="k", lw=1)
    b.axhline(0.5, color="tab:red", lw=1, ls=":", label="the loop stops (0.5 mm)")
    b.set(
        xlabel="target theta (deg)",
        ylabel="nearest approach to a range end over the run (mm)",
        ylim=(-0.5, 16),
    )
    b.set_title("How close each range end came (true samples, every tick)")
    b.legend(fontsize=7, loc="upper right")
    b.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path, dpi=100)


def draw_tour(result, path: Path) -> Path:
    """A tour (``study.tour``): left, the slide in the stage frame [mm] with
    its cores (name, angle, visit number), the visiting order and the track
    of the optical axis over the slide during the tour; right, the final
    microscope image at each core, laid out as on the slide, with its error
    by ground truth."""
    plt = _pyplot()
    spec = result.spec
    rows, cols = spec.rows, spec.cols
    fig = plt.figure(figsize=(6 + 2.6 * cols, max(6.0, 2.6 * rows)))
    grid = fig.add_gridspec(rows, cols + 2, width_ratios=[1.2, 1.2] + [1.0] * cols)
    a = fig.add_subplot(grid[:, :2])
    for move in result.moves:
        s = move.samples
        c, sn = np.cos(s["theta"]), np.sin(s["theta"])
        # The optical axis (world origin) in the stage frame: R(-theta) (0 - O).
        ax_x, ax_y = -(c * s["x"] + sn * s["y"]), -(-sn * s["x"] + c * s["y"])
        a.plot(ax_x * 1e3, ax_y * 1e3, color="tab:blue", lw=0.5, alpha=0.45)
    by_name = {r.core: r for r in result.cores}
    for core in spec.cores():
        x, y = (v * 1e3 for v in core.offset)
        done = core.name in by_name
        a.add_patch(plt.Circle((x, y), 0.3, color=(0.8, 0.35, 0.45), alpha=0.9 if done else 0.3))
        visit = f" #{by_name[core.name].visit}" if done else ""
        a.annotate(
            f"{core.name}{visit}\n{math.degrees(core.theta):+.1f} deg",
            (x, y + 0.38),
            ha="center",
            fontsize=8,
        )
    st = spec.start
    c0, s0 = math.cos(st.theta), math.sin(st.theta)
    first = -np.array([c0 * st.x + s0 * st.y, -s0 * st.x + c0 * st.y]) * 1e3  # the axis at the start
    pts = [first] + [np.array(c.offset) * 1e3 for c in result.order]
    for p0, p1 in itertools.pairwise(pts):
        a.annotate("", p1, p0, arrowprops={"arrowstyle": "->", "color": "0.3", "lw": 1.0})
    half = (max(rows, cols) - 1) / 2 * spec.pitch * 1e3 + 0.9
    a.set(xlim=(-half, half), ylim=(-half, half + 0.3), xlabel="x, stage frame (mm)", ylabel="y (mm)")
    a.set_aspect("equal")
    a.set_title(
        f"{spec.title}\norder {spec.order}: {' '.join(c.name for c in result.order)}; "
        f"{result.total_time:.0f} s\n(blue: the optical axis over the slide, arrows: the visits)",
        fontsize=9,
    )
    for i, core in enumerate(spec.cores()):
        b = fig.add_subplot(grid[i // cols, 2 + i % cols])
        b.set_xticks([])
        b.set_yticks([])
        image = result.images.get(core.name)
        if image is not None:
            b.imshow(image)
        r = by_name.get(core.name)
        if r is not None:
            e = r.true_error
            b.set_title(f"{core.name}: {e[0]:+.2f}, {e[1]:+.2f} um, {e[2]:+.4f} deg", fontsize=7)
        else:
            b.set_title(f"{core.name}: not visited", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path, dpi=90)

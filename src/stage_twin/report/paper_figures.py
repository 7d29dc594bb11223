"""Pictures and tables of the paper's figures, drawn from ``stage_twin.study.paper`` data.

Each ``write_NAME(data, out_dir)`` writes ``NAME.png`` and the numbers behind
it as CSV (pyarrow.csv, units in the column names: um, mm, deg, V) into
``out_dir`` and returns a ``FigureOutput`` with the paths and one headline
number beside the paper's value (None where the paper prints none). The
functions only draw: they never run a study or a controller. Typical use::

    from stage_twin.report import paper_figures as pf
    from stage_twin.study import paper

    out = pf.write_fig8(paper.fiber_calibration_data(), Path("runs/paper"))
    print(out.headline)

=============  ===========================  ========================================
NAME           data (``study.paper``)       headline (paper's value)
=============  ===========================  ========================================
fig8           ``fiber_calibration_data``   ADC count at y_Q^B = 47.5 mm (none)
workspace      ``workspace_data``           centred square at +10 deg (32 mm)
controllab.    ``controllability_data``     rank of G3 (4)
mismatch       ``mismatch_map_data``        paper/twin thetadot at home (+1 implied)
spirals        ``spiral_data``              slope a for Fig. 7 (-0.7414)
fig10          ``microscope_frames``        image theta at the end (Table II, I)
fig11          ``core_traces``              core's end distance from target (I)
fig12          ``error_traces``             final position error (Table II, M)
=============  ===========================  ========================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_path
from ..study import paper as data_mod
from .figures import _pyplot, save_png

__all__ = [
    "FIGURE_WRITERS",
    "FigureOutput",
    "Headline",
    "write_controllability",
    "write_fig8",
    "write_fig10",
    "write_fig11",
    "write_fig12",
    "write_mismatch",
    "write_spirals",
    "write_workspace",
]

DEG = math.pi / 180
LIMIT_COLOURS = ("#d95f02", "#e6ab02", "#1b9e77", "#7570b3", "#a6cee3")
"""One colour per ``study.paper.LIMIT_NAMES``."""


@dataclass(frozen=True)
class Headline:
    """One number of a figure beside the paper's."""

    what: str
    value: float
    unit: str
    paper: float | None
    """The paper's value (None: the paper prints none)."""
    note: str = ""

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        theirs = "not printed" if self.paper is None else f"{self.paper:.6g}{unit}"
        text = f"{self.what}: {self.value:.6g}{unit} (paper: {theirs})"
        return f"{text}; {self.note}" if self.note else text


@dataclass(frozen=True)
class FigureOutput:
    name: str
    png: Path
    csv: tuple[Path, ...]
    headline: Headline


# -- helpers --------------------------------------------------------------------------------
def _write_csv(path: Path, columns: dict[str, Any]) -> Path:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    with atomic_path(path, "figure data") as tmp:
        pacsv.write_csv(pa.table({k: np.asarray(v) for k, v in columns.items()}), tmp)
    return path


def _save(fig, out_dir: Path, name: str, dpi: int = 110) -> Path:
    return save_png(fig, out_dir / f"{name}.png", dpi)


def _out(out_dir: Path | str) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out


# -- Fig. 8 ---------------------------------------------------------------------------------
def write_fig8(d: data_mod.FiberCalibration, out_dir: Path | str) -> FigureOutput:
    """Fig. 8: the paper's calibration curve with the twin's lookup table, the
    table's interpolation error, and one ADC count in um along the guide travel."""
    out = _out(out_dir)
    plt = _pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(16, 5.2))
    p1, p2, p3, p4 = d.p
    a = ax[0]
    a.plot(d.voltage, d.distance * 1e3, "k-", lw=1.5, label=f"paper: y = {p1} e^({p2} x + {p3}) {p4:+}")
    every = max(1, len(d.lut_voltage) // 40)
    a.plot(
        d.lut_voltage[::every],
        d.lut_distance[::every] * 1e3,
        "o",
        ms=4,
        mfc="none",
        color="C0",
        label=f"twin lookup table ({len(d.lut_voltage)} entries, 1 in {every} shown)",
    )
    a.axhspan(d.travel[0] * 1e3, d.travel[-1] * 1e3, color="C2", alpha=0.12, label="guide travel of y_Q^B")
    a.axvline(d.adc_range, color="C3", ls="--", lw=1, label=f"ADC limit +{d.adc_range:g} V")
    a.axhline(
        d.saturation_distance * 1e3,
        color="C3",
        ls=":",
        lw=1,
        label=f"y at +{d.adc_range:g} V: {d.saturation_distance * 1e3:.1f} mm",
    )
    v_home = float(np.interp(d.home_distance, d.distance[::-1], d.voltage[::-1]))
    a.plot(v_home, d.home_distance * 1e3, "r*", ms=12, label=f"home: {d.home_distance * 1e3:.1f} mm")
    a.set(
        xlabel="amplifier voltage x (V)",
        ylabel="distance y = y_Q^B (mm)",
        title="calibration curve and lookup table",
    )
    a.legend(fontsize=8, loc="upper right")
    a = ax[1]
    a.plot(d.lut_midpoint, d.lut_error * 1e9, "C0-", lw=1, label="table - curve, between entries")
    a.axhline(d.lut_error_bound * 1e9, color="k", ls="--", lw=1, label="bound h^2/8 max|y''|")
    a.axhline(-d.lut_error_bound * 1e9, color="k", ls="--", lw=1)
    a.set(xlabel="amplifier voltage x (V)", ylabel="interpolation error (nm)", title="lookup-table error")
    a.legend(fontsize=8)
    a = ax[2]
    a.plot(d.travel * 1e3, d.resolution * 1e6, "C1-", lw=1.5, label=f"one ADC count ({d.lsb * 1e3:.3f} mV)")
    a.axvspan(
        d.travel[0] * 1e3,
        d.saturation_distance * 1e3,
        color="C3",
        alpha=0.12,
        label=f"ADC saturated (> {d.adc_range:g} V, y < {d.saturation_distance * 1e3:.1f} mm)",
    )
    a.plot(
        d.home_distance * 1e3,
        d.home_resolution * 1e6,
        "r*",
        ms=12,
        label=f"home: {d.home_resolution * 1e6:.2f} um",
    )
    a.set(xlabel="y_Q^B (mm)", ylabel="distance of one count (um)", title="ADC quantisation along the guide")
    a.legend(fontsize=8, loc="upper left")
    fig.suptitle("Fig. 8: fiber-optic sensor (Keyence FU-77, 16-bit ADC): paper's fit, twin's table")
    fig.tight_layout()
    png = _save(fig, out, "fig8")
    csv = (
        _write_csv(out / "fig8_curve.csv", {"voltage_V": d.voltage, "distance_mm": d.distance * 1e3}),
        _write_csv(out / "fig8_lut.csv", {"voltage_V": d.lut_voltage, "distance_mm": d.lut_distance * 1e3}),
        _write_csv(out / "fig8_lut_error.csv", {"voltage_V": d.lut_midpoint, "error_nm": d.lut_error * 1e9}),
        _write_csv(
            out / "fig8_resolution.csv",
            {
                "y_qb_mm": d.travel * 1e3,
                "voltage_V": d.travel_voltage,
                "count_um": d.resolution * 1e6,
                "adc_saturated": d.travel < d.saturation_distance,
            },
        ),
    )
    head = Headline(
        "one ADC count at y_Q^B = 47.5 mm",
        d.home_resolution * 1e6,
        "um",
        None,
        "the paper prints only p and R^2 = 0.9978; the ADC saturates below "
        f"{d.saturation_distance * 1e3:.2f} mm",
    )
    return FigureOutput("fig8", png, csv, head)


# -- workspace --------------------------------------------------------------------------------
PAPER_SQUARE_MM = {0.0: 63.0, 10.0: 32.0, -10.0: 32.0}
"""Sec. V: 63 x 63 mm at 0 deg (the strokes), 32 x 32 mm at +-10 deg."""
PAPER_HAND_RANGE_DEG = 28.5
"""Sec. III-A and V: [-28.5, 28.5] deg turned by hand (printed "2.5" and "28:5")."""
PAPER_CONTROL_RANGE_DEG = 10.0
"""Sec. V: the paper's controller reaches +-10 deg."""


def _region_outline(a, sl: data_mod.WorkspaceSlice, which: str, **style) -> None:
    mask = sl.reachable(which).astype(float)
    if mask.any():
        a.contour(sl.x * 1e3, sl.y * 1e3, mask, levels=[0.5], **style)


def write_workspace(
    d: data_mod.WorkspaceData,
    out_dir: Path | str,
    reach: Sequence[data_mod.AngleReach] | None = None,
) -> FigureOutput:
    """Workspace of Sec. V at each theta (which limit bounds each point, the
    regions of the strokes alone, of the mechanism and of what the fiber ADC
    sees, the paper's squares) and the angular range: by hand at home, and,
    given ``study.paper.angle_reach`` results, the largest angle each run reached."""
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    out = _out(out_dir)
    plt = _pyplot()
    n = len(d.slices)
    cols = 3
    rows = math.ceil((n + 1) / cols)
    fig, ax = plt.subplots(rows, cols, figsize=(5.2 * cols, 5.0 * rows), squeeze=False)
    cmap = ListedColormap(["white", *LIMIT_COLOURS[:4]])
    for i, sl in enumerate(d.slices):
        a = ax.flat[i]
        deg = math.degrees(sl.theta)
        b = sl.binding("mechanism")
        a.pcolormesh(sl.x * 1e3, sl.y * 1e3, b + 1, cmap=cmap, vmin=-0.5, vmax=4.5, shading="nearest")
        _region_outline(a, sl, "strokes", colors="0.3", linestyles="--", linewidths=1.5)
        _region_outline(a, sl, "mechanism", colors="k", linewidths=1.5)
        _region_outline(a, sl, "sensed", colors="C0", linestyles=":", linewidths=2)
        side = sl.centred_side["mechanism"] * 1e3
        a.add_patch(Rectangle((-side / 2, -side / 2), side, side, fill=False, ec="k", lw=1, ls="-."))
        paper = PAPER_SQUARE_MM.get(round(deg, 6))
        if paper is not None:
            a.add_patch(
                Rectangle((-paper / 2, -paper / 2), paper, paper, fill=False, ec="r", lw=1.5, ls="--")
            )
        a.plot(0, 0, "k+", ms=10)
        title = f"theta = {deg:+g} deg: square {side:.1f} mm"
        if paper is not None:
            title += f" (paper {paper:g})"
        a.set(title=title, xlabel="x_O (mm)", ylabel="y_O (mm)")
        a.set_aspect("equal")
    legend: list[Any] = [
        Patch(fc=c, ec="none", label=f"beyond {name}")
        for c, name in zip(LIMIT_COLOURS, data_mod.LIMIT_NAMES[:4])
    ]
    legend += [
        Line2D([], [], color="0.3", ls="--", lw=1.5, label="PZT strokes only"),
        Line2D([], [], color="k", label="strokes + guide travel (twin)"),
        Line2D([], [], color="C0", ls=":", lw=2, label="... + fiber ADC in range"),
        Line2D([], [], color="k", ls="-.", label="largest centred square"),
        Line2D([], [], color="r", ls="--", lw=1.5, label="paper's square (Sec. V)"),
    ]
    fig.legend(handles=legend, fontsize=8, loc="lower center", ncol=5, frameon=False)
    a = ax.flat[n]
    lo, hi = (math.degrees(v) for v in d.hand_range)
    slo, shi = (math.degrees(v) for v in d.hand_range_sensed)
    bars = [
        ("paper, by hand", -PAPER_HAND_RANGE_DEG, PAPER_HAND_RANGE_DEG, "r"),
        ("twin, by hand (guides)", lo, hi, "k"),
        ("twin, by hand, ADC in range", slo, shi, "C0"),
        ("paper, under control", -PAPER_CONTROL_RANGE_DEG, PAPER_CONTROL_RANGE_DEG, "r"),
    ]
    for k, (_label, b0, b1, c) in enumerate(bars):
        a.barh(k, b1 - b0, left=b0, color=c, alpha=0.35, height=0.6)
        a.text(b1 + 0.5, k, f"[{b0:+.1f}, {b1:+.1f}]", va="center", fontsize=8)
    labels = [b[0] for b in bars]
    if reach:
        by_ctrl: dict[str, list[data_mod.AngleReach]] = {}
        for r in reach:
            by_ctrl.setdefault(r.controller, []).append(r)
        for j, (ctrl, rs) in enumerate(by_ctrl.items()):
            k = len(bars) + j
            labels.append(f"runs, {ctrl}\n(o settled, x not)")
            for r in rs:
                mark = "o" if r.converged else "x"
                a.plot(math.degrees(r.largest_theta), k, mark, color="C1" if r.converged else "C3", ms=7)
            worst = max(rs, key=lambda r: abs(r.largest_theta))
            why = "settled" if worst.stopped_by is None else f"stopped: {worst.stopped_by}"
            a.text(math.degrees(worst.largest_theta) + 2, k, why, va="center", ha="left", fontsize=7)
    a.set_yticks(range(len(labels)), labels, fontsize=8)
    a.set(xlim=(-36, 48), xlabel="theta (deg)", title="angular range from home; largest |theta| of runs")
    a.axvline(0, color="grey", lw=0.5)
    for extra in ax.flat[n + 1 :]:
        extra.axis("off")
    fig.suptitle("Workspace of O (Sec. V) from the PZT strokes, guide travel and fiber-optic ADC range")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    png = _save(fig, out, "workspace")
    ext_rows: dict[str, list] = {
        k: []
        for k in (
            "theta_deg",
            "region",
            "x_lo_mm",
            "x_hi_mm",
            "y_lo_mm",
            "y_hi_mm",
            "centred_side_mm",
            "paper_side_mm",
        )
    }
    for sl in d.slices:
        deg = math.degrees(sl.theta)
        for region, box in sl.extent.items():
            for key, v in zip(("x_lo_mm", "x_hi_mm", "y_lo_mm", "y_hi_mm"), box):
                ext_rows[key].append(v * 1e3)
            ext_rows["theta_deg"].append(deg)
            ext_rows["region"].append(region)
            ext_rows["centred_side_mm"].append(sl.centred_side[region] * 1e3)
            ext_rows["paper_side_mm"].append(
                PAPER_SQUARE_MM.get(round(deg, 6), math.nan) if region != "sensed" else math.nan
            )
    grid: dict[str, list] = {"theta_deg": [], "x_mm": [], "y_mm": [], "binding_limit": [], "adc_in_range": []}
    names = np.array(["", *data_mod.LIMIT_NAMES[:4]])
    for sl in d.slices:
        xx, yy = np.meshgrid(sl.x, sl.y)
        grid["theta_deg"].append(np.full(xx.size, math.degrees(sl.theta)))
        grid["x_mm"].append(xx.ravel() * 1e3)
        grid["y_mm"].append(yy.ravel() * 1e3)
        grid["binding_limit"].append(names[sl.binding("mechanism").ravel() + 1])
        grid["adc_in_range"].append((sl.excess[4] == 0).ravel())
    csv = [
        _write_csv(out / "workspace_extents.csv", ext_rows),
        _write_csv(out / "workspace_grid.csv", {k: np.concatenate(v) for k, v in grid.items()}),
        _write_csv(
            out / "workspace_angular_range.csv",
            {
                "case": [b[0] for b in bars],
                "theta_lo_deg": [b[1] for b in bars],
                "theta_hi_deg": [b[2] for b in bars],
            },
        ),
    ]
    if reach:
        csv.append(
            _write_csv(
                out / "workspace_reach.csv",
                {
                    "label": [r.label for r in reach],
                    "controller": [r.controller for r in reach],
                    "target_theta_deg": [math.degrees(r.target_theta) for r in reach],
                    "largest_theta_deg": [math.degrees(r.largest_theta) for r in reach],
                    "converged": [r.converged for r in reach],
                    "stopped_by": [r.stopped_by or "" for r in reach],
                    "reason": [r.reason for r in reach],
                },
            )
        )
    at10 = d.slice(10 * DEG)
    head = Headline(
        f"largest centred square of O at theta = {math.degrees(at10.theta):+g} deg",
        at10.centred_side["mechanism"] * 1e3,
        "mm",
        PAPER_SQUARE_MM.get(round(math.degrees(at10.theta), 6)),
        f"0 deg: {d.slice(0.0).centred_side['strokes'] * 1e3:.1f} mm by the strokes alone (paper 63), "
        f"{d.slice(0.0).centred_side['mechanism'] * 1e3:.1f} mm with the guides; by hand at home "
        f"[{lo:+.1f}, {hi:+.1f}] deg (paper +-28.5, the twin's guide travel is derived from it)",
    )
    return FigureOutput("workspace", png, tuple(csv), head)


# -- controllability ------------------------------------------------------------------------------
PAPER_RANKS = (2, 3, 4)
"""Eq. 17 as printed: rank(G1), rank(G2), rank(G3)."""


def write_controllability(d: data_mod.ControllabilityData, out_dir: Path | str) -> FigureOutput:
    """Eq. 17 over the workspace: the smallest singular value of G3 (log
    scale; below rtol it counts as zero, so the rank is 3, not the paper's
    4) with the ranks found, per model and theta; and the first integral
    phi = alpha - atan(Y_O / X_O) along a run."""
    from matplotlib.colors import LogNorm

    out = _out(out_dir)
    plt = _pyplot()
    k = max(len(m.thetas) for m in d.maps)
    rows = len(d.maps) + (1 if d.first_integral is not None else 0)
    fig = plt.figure(figsize=(5.0 * k + 1.0, 4.6 * rows))
    gs = fig.add_gridspec(rows, k + 1, width_ratios=[1.0] * k + [0.05])
    norm = LogNorm(1e-12, 1.0)
    mesh = None
    for i, m in enumerate(d.maps):
        for j, th in enumerate(m.thetas):
            a = fig.add_subplot(gs[i, j])
            sv = m.smallest_sv[j, :, :, 2]
            mesh = a.pcolormesh(
                m.x * 1e3, m.y * 1e3, np.clip(sv, 1e-12, 1.0), norm=norm, cmap="viridis", shading="nearest"
            )
            ok = m.ranks[j, :, :, 0] >= 0
            found = sorted({tuple(r) for r in m.ranks[j][ok]})
            ranks = "; ".join(", ".join(map(str, r)) for r in found)
            a.set_title(
                f"{m.model} model, theta = {math.degrees(th):+g} deg\n"
                f"ranks {ranks} at {int(ok.sum())} points (paper {', '.join(map(str, PAPER_RANKS))})\n"
                f"max sigma4/sigma1(G3) = {np.nanmax(sv):.1e}, "
                f"min sigma3/sigma1(G2) = {np.nanmin(m.smallest_sv[j, :, :, 1]):.2f}",
                fontsize=9,
            )
            a.set(xlabel="x_O (mm)", ylabel="y_O (mm)")
            a.set_aspect("equal")
    if mesh is not None:
        cax = fig.add_subplot(gs[: len(d.maps), k])
        cb = fig.colorbar(mesh, cax=cax)
        cb.set_label(f"smallest / largest singular value of G3 (-); red: rank threshold {d.rtol:g}")
        cb.ax.axhline(d.rtol, color="r", lw=2)
    fi = d.first_integral
    csv = []
    if fi is not None:
        a = fig.add_subplot(gs[len(d.maps), :k])
        floor = 1e-18
        a.semilogy(
            fi.t,
            np.maximum(np.abs(fi.phi_mechanism), floor),
            label="twin: alpha from carriage (Table I) - atan(Y_O/X_O)",
        )
        for name, phi in fi.phi_model.items():
            a.semilogy(
                fi.t,
                np.maximum(np.abs(phi), floor),
                label=f"Eq. 13, {name} model, alpha integrated as a 4th state: phi(t) - phi(0)",
            )
        a.axhline(
            fi.alpha_range,
            color="k",
            ls="--",
            lw=1,
            label=f"change of alpha itself: {fi.alpha_range:.3f} rad",
        )
        a.set(
            xlabel="t (s)",
            ylabel="|phi| (rad)",
            title=f"first integral phi = alpha - atan(Y_O / X_O) along the run '{fi.label}'",
            ylim=(floor, 1e3),
        )
        a.legend(fontsize=8, loc="upper right", ncol=2)
        csv.append(
            _write_csv(
                out / "controllability_first_integral.csv",
                {
                    "t_s": fi.t,
                    "phi_mechanism_rad": fi.phi_mechanism,
                    **{f"phi_eq13_{n}_rad": v for n, v in fi.phi_model.items()},
                },
            )
        )
    fig.suptitle(
        "Controllability (Eq. 14-17): the Lie-bracket closure has rank 3, not 4; alpha is not a state"
    )
    fig.tight_layout()
    png = _save(fig, out, "controllability")
    cols: dict[str, list] = {
        k2: []
        for k2 in (
            "model",
            "theta_deg",
            "x_mm",
            "y_mm",
            "rank_g1",
            "rank_g2",
            "rank_g3",
            "sv_g1",
            "sv_g2",
            "sv_g3",
        )
    }
    for m in d.maps:
        for j, th in enumerate(m.thetas):
            for iy, y in enumerate(m.y):
                for ix, x in enumerate(m.x):
                    if m.ranks[j, iy, ix, 0] < 0:
                        continue
                    cols["model"].append(m.model)
                    cols["theta_deg"].append(math.degrees(th))
                    cols["x_mm"].append(x * 1e3)
                    cols["y_mm"].append(y * 1e3)
                    for q in range(3):
                        cols[f"rank_g{q + 1}"].append(int(m.ranks[j, iy, ix, q]))
                        cols[f"sv_g{q + 1}"].append(float(m.smallest_sv[j, iy, ix, q]))
    csv.insert(0, _write_csv(out / "controllability_ranks.csv", cols))
    top = max(int(m.ranks[..., 2].max()) for m in d.maps)
    gap = min(float(np.nanmin(m.smallest_sv[..., 1])) for m in d.maps) / max(
        float(np.nanmax(m.smallest_sv[..., 2])) for m in d.maps
    )
    note = f"at every reachable grid point of {len(d.maps)} models; sigma_3(G2) / max sigma_4(G3) = {gap:.1e}"
    if fi is not None:
        worst = max(float(np.abs(v).max()) for v in fi.phi_model.values())
        note += f"; |phi| along the run <= {worst:.1e} rad (Eq. 13)"
    return FigureOutput(
        "controllability", png, tuple(csv), Headline("rank of G3 (Eq. 17)", top, "", PAPER_RANKS[2], note)
    )


# -- model mismatch ------------------------------------------------------------------------------
def _subcells(values: np.ndarray) -> np.ndarray:
    """(n, n, d) with d = 4 directions -> (2n, 2n) image, each cell split 2 x 2:
    [[d0, d1], [d3, d2]] from the lower left, counter-clockwise like the angle."""
    n_y, n_x, dirs = values.shape
    if dirs != 4:
        raise ValueError(f"the mismatch map draws 4 input directions per cell, got {dirs}")
    img = np.full((2 * n_y, 2 * n_x), math.nan)
    img[0::2, 0::2] = values[..., 0]
    img[0::2, 1::2] = values[..., 1]
    img[1::2, 1::2] = values[..., 2]
    img[1::2, 0::2] = values[..., 3]
    return img


def write_mismatch(
    d: data_mod.MismatchMap, out_dir: Path | str, models=("paper", "physical")
) -> FigureOutput:
    """thetadot of each model over the twin's (ratio model/twin, 1 = right,
    < 0 = wrong sign, grey = near the null space of G_theta) over x-y at each
    theta, each grid cell split into the four input directions, per friction case."""
    out = _out(out_dir)
    plt = _pyplot()
    rows = [(m, fi, f) for m in models for fi, f in enumerate(d.frictions)]
    k = len(d.thetas)
    fig = plt.figure(figsize=(4.4 * k + 1.6, 4.0 * len(rows)))
    gs = fig.add_gridspec(len(rows), k + 1, width_ratios=[1.0] * k + [0.06])
    cmap = plt.get_cmap("RdBu").with_extremes(bad="0.75")
    step = d.x[1] - d.x[0] if len(d.x) > 1 else 1e-3
    extent = (
        (d.x[0] - step / 2) * 1e3,
        (d.x[-1] + step / 2) * 1e3,
        (d.y[0] - step / 2) * 1e3,
        (d.y[-1] + step / 2) * 1e3,
    )
    im = None
    for i, (model, fi, fname) in enumerate(rows):
        ratio = d.ratio(model)[fi]
        for j, th in enumerate(d.thetas):
            a = fig.add_subplot(gs[i, j])
            im = a.imshow(
                _subcells(ratio[j]),
                origin="lower",
                extent=extent,
                cmap=cmap,
                vmin=-2,
                vmax=2,
                interpolation="nearest",
            )
            for e in (d.x[:-1] + step / 2) * 1e3:
                a.axvline(e, color="white", lw=2.5)
            for e in (d.y[:-1] + step / 2) * 1e3:
                a.axhline(e, color="white", lw=2.5)
            r = ratio[j]
            ok = np.isfinite(r)
            a.set_title(
                f"{model}/twin, friction {fname}, theta = {math.degrees(th):+g} deg\n"
                f"median {np.median(r[ok]):+.2f}, wrong sign {100 * np.mean(r[ok] < 0):.0f} %",
                fontsize=9,
            )
            a.set(xlabel="x_O (mm)", ylabel="y_O (mm)")
    cax = fig.add_subplot(gs[:, k])
    cb = fig.colorbar(im, cax=cax)
    cb.set_label("thetadot model / twin (1 = model right; < 0 = wrong sign; grey: near null space)")
    cb.ax.axhline(1.0, color="k", lw=2)
    dirs = ", ".join(f"{v:g}" for v in d.directions_deg)
    fig.suptitle(
        f"Passive DOF: model thetadot over the twin's at |u| = {d.speed * 1e3:g} mm/s. "
        "Each cell: 2 x 2 input "
        f"directions phi = [{dirs}] deg of u = (u1, u2),\nlower left, lower right, upper right, upper left "
        "(the paper's Eq. 10 against the zero-momentum physical model)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    key = fig.add_axes((0.915, 0.955, 0.045, 0.035))
    key.imshow(_subcells(np.arange(4.0).reshape(1, 1, 4)), origin="lower", cmap="Greys", vmin=-4, vmax=8)
    for (row, col), q in {(0, 0): 0, (0, 1): 1, (1, 1): 2, (1, 0): 3}.items():
        key.text(col, row, f"{d.directions_deg[q]:g}", ha="center", va="center", fontsize=7)
    key.set_xticks([])
    key.set_yticks([])
    key.set_title("phi (deg)", fontsize=7)
    png = _save(fig, out, "mismatch")
    cols: dict[str, list] = {
        c: [] for c in ("friction", "theta_deg", "x_mm", "y_mm", "direction_deg", "twin_rad_s", "near_null")
    }
    for m in d.predictions:
        cols[f"{m}_rad_s"] = []
    for fi, fname in enumerate(d.frictions):
        for j, th in enumerate(d.thetas):
            for iy, y in enumerate(d.y):
                for ix, x in enumerate(d.x):
                    for q, phi in enumerate(d.directions_deg):
                        idx = (fi, j, iy, ix, q)
                        cols["friction"].append(fname)
                        cols["theta_deg"].append(math.degrees(th))
                        cols["x_mm"].append(x * 1e3)
                        cols["y_mm"].append(y * 1e3)
                        cols["direction_deg"].append(phi)
                        cols["twin_rad_s"].append(d.twin[idx])
                        cols["near_null"].append(bool(d.near_null[idx]))
                        for m, v in d.predictions.items():
                            cols[f"{m}_rad_s"].append(v[idx])
    csv = (_write_csv(out / "mismatch_map.csv", cols),)
    # Headline: the paper model at home with friction off, median over the directions.
    j0 = int(np.argmin(np.abs(d.thetas)))
    ix, iy = int(np.argmin(np.abs(d.x))), int(np.argmin(np.abs(d.y)))
    f0 = d.frictions.index("off") if "off" in d.frictions else 0
    home = d.ratio("paper")[f0, j0, iy, ix]
    head = Headline(
        f"paper (Eq. 10) / twin thetadot at home, friction {d.frictions[f0]}, median over directions",
        float(np.nanmedian(home)),
        "",
        1.0,
        f"the paper's model implies +1; wrong sign in {100 * d.sign_wrong('paper'):.0f} % of the map "
        f"(physical model: {100 * d.sign_wrong('physical'):.0f} %)",
    )
    return FigureOutput("mismatch", png, csv, head)


# -- thetadot = 0 spirals ------------------------------------------------------------------------
PAPER_SLOPE_FIG7 = -0.7414
"""Sec. IV-D: slope a of the sliding line for [1 mm, 2 mm, 1 deg] (experiments/fig7.toml)."""

MODEL_STYLE = {"paper": ("C3", "Eq. 10 (paper)"), "physical": ("C0", "physical (zero momentum)")}


def write_spirals(d: data_mod.SpiralData, out_dir: Path | str) -> FigureOutput:
    """The thetadot = 0 paths at fixed theta (log spirals about the node), the
    straight sliding lines of Eq. 24 through each target, and the angle
    between line and path along the line: zero only at theta = 0."""
    out = _out(out_dir)
    plt = _pyplot()
    n = len(d.panels)
    cols = 2
    rows = math.ceil((n + 1) / cols)
    fig, grid = plt.subplots(rows, cols, figsize=(7.5 * cols, 7.0 * rows), squeeze=False)
    ax = grid.ravel()
    for extra in ax[n + 1 :]:
        extra.axis("off")
    path_rows: dict[str, list] = {
        c: [] for c in ("panel", "theta_deg", "path", "kind", "model", "x_mm", "y_mm")
    }

    def keep(i: int, p, kind: str, model: str, key: int) -> None:
        path_rows["panel"].append(np.full(len(p), i))
        path_rows["theta_deg"].append(np.degrees(p[:, 2]))
        path_rows["path"].append(np.full(len(p), key))
        path_rows["kind"].append(np.full(len(p), kind))
        path_rows["model"].append(np.full(len(p), model))
        path_rows["x_mm"].append(p[:, 0] * 1e3)
        path_rows["y_mm"].append(p[:, 1] * 1e3)

    for i, pn in enumerate(d.panels):
        a = ax[i]
        t = pn.target
        deg = math.degrees(t.theta)
        for q, path in enumerate(pn.family):
            a.plot(
                path[:, 0] * 1e3,
                path[:, 1] * 1e3,
                color="0.7",
                lw=0.8,
                label="physical thetadot = 0 paths" if q == 0 else None,
            )
            keep(i, path, "family", "physical", q)
        span = np.array([-25.0, 25.0])
        for m, (c, name) in MODEL_STYLE.items():
            a.plot(
                *(pn.through_target[m][:, :2].T * 1e3), color=c, lw=2, label=f"{name}: path through target"
            )
            a.plot(
                *(pn.through_start[m][:, :2].T * 1e3),
                color=c,
                lw=1.2,
                ls="-.",
                label=f"{name}: step-2 path from start",
            )
            keep(i, pn.through_target[m], "through_target", m, -1)
            keep(i, pn.through_start[m], "through_start", m, -2)
            x = span / math.hypot(1, pn.slopes[m]) + t.x * 1e3
            a.plot(
                x,
                pn.slopes[m] * (x - t.x * 1e3) + t.y * 1e3,
                color=c,
                ls="--",
                lw=1.2,
                label=f"{name}: straight sliding line (Eq. 24)",
            )
            a.plot(*(pn.nodes[m] * 1e3), "o", color=c, mfc="none", ms=9, mew=2)
        a.plot(*(pn.node * 1e3), "k.", ms=6, label="nodes: X* (physical, dot), Eq. 10 (red ring)")
        for m, (c, name) in MODEL_STYLE.items():
            st = pn.step2_start[m]
            a.plot(st[0] * 1e3, st[1] * 1e3, "s", color=c, mec="k", ms=7, label=f"{name}: end of step 1")
        if math.isfinite(pn.meeting_radius):
            a.text(
                0.98,
                0.02,
                f"physical step-2 path meets the line\n{pn.meeting_radius:.1e} m from X*",
                transform=a.transAxes,
                ha="right",
                va="bottom",
                fontsize=8,
                bbox={"fc": "white", "alpha": 0.85, "ec": "none"},
            )
        if i == 0 and d.run is not None:
            s = d.run.samples
            a.plot(s["x"] * 1e3, s["y"] * 1e3, "C2-", lw=1.5, label=f"run: {d.run.label}")
        a.plot(t.x * 1e3, t.y * 1e3, "r*", ms=14, label="target")
        title = (
            f"theta = {deg:g} deg, target [{t.x * 1e6:g} um, {t.y * 1e6:g} um]\n"
            f"a = {pn.slopes['paper']:.4f} (Eq. 10), {pn.slopes['physical']:.4f} (physical)"
        )
        if abs(deg - 1.0) < 1e-9 and abs(t.x - 1e-3) < 1e-12 and abs(t.y - 2e-3) < 1e-12:
            title += f"; Fig. 7, paper prints {PAPER_SLOPE_FIG7}"
        _region_outline(a, pn.workspace, "mechanism", colors="k", linewidths=1)
        a.plot([], [], "k-", lw=1, label="workspace (strokes + guides)")
        a.set(title=title, xlabel="x_O (mm)", ylabel="y_O (mm)", xlim=(-35, 35), ylim=(-35, 40))
        a.set_aspect("equal")
    handles, labels = ax[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=9, loc="lower center", ncol=3, frameon=False)
    a = ax[n]
    for i, pn in enumerate(d.panels):
        for m, (c, name) in MODEL_STYLE.items():
            a.plot(
                pn.line_s * 1e3,
                np.degrees(pn.line_angle[m]),
                color=c,
                ls=("-", "--", ":", "-.")[i % 4],
                label=f"{name}, theta = {math.degrees(pn.target.theta):g} deg",
            )
    a.set(
        xlabel="distance along the sliding line from the target (mm)",
        ylabel="angle from line to thetadot = 0 motion (deg)",
        title="does the straight line follow a thetadot = 0 path?\n"
        "(0 = yes; it is theta (physical), theta/2 (Eq. 10))",
    )
    a.legend(fontsize=8)
    fig.suptitle(
        "Step 2-3 of Sec. IV: at fixed theta the thetadot = 0 paths are log spirals about a node; "
        "the straight sliding line of Eq. 24 is one only at theta = 0"
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.97))
    png = _save(fig, out, "spirals")
    lines: dict[str, list] = {
        c: []
        for c in (
            "theta_deg",
            "target_x_um",
            "target_y_um",
            "model",
            "slope_contour",
            "slope_tangent_jd",
            "node_x_mm",
            "node_y_mm",
            "line_angle_deg_min",
            "line_angle_deg_max",
            "step2_start_x_mm",
            "step2_start_y_mm",
            "meeting_radius_m",
        )
    }
    angle: dict[str, list] = {c: [] for c in ("theta_deg", "model", "s_mm", "angle_deg")}
    for pn in d.panels:
        for m in MODEL_STYLE:
            lines["theta_deg"].append(math.degrees(pn.target.theta))
            lines["target_x_um"].append(pn.target.x * 1e6)
            lines["target_y_um"].append(pn.target.y * 1e6)
            lines["model"].append(m)
            lines["slope_contour"].append(pn.slopes[m])
            lines["slope_tangent_jd"].append(pn.tangents[m])
            lines["node_x_mm"].append(pn.nodes[m][0] * 1e3)
            lines["node_y_mm"].append(pn.nodes[m][1] * 1e3)
            lines["line_angle_deg_min"].append(float(np.degrees(pn.line_angle[m]).min()))
            lines["line_angle_deg_max"].append(float(np.degrees(pn.line_angle[m]).max()))
            lines["step2_start_x_mm"].append(pn.step2_start[m][0] * 1e3)
            lines["step2_start_y_mm"].append(pn.step2_start[m][1] * 1e3)
            lines["meeting_radius_m"].append(pn.meeting_radius if m == "physical" else math.nan)
            angle["theta_deg"].append(np.full(len(pn.line_s), math.degrees(pn.target.theta)))
            angle["model"].append(np.full(len(pn.line_s), m))
            angle["s_mm"].append(pn.line_s * 1e3)
            angle["angle_deg"].append(np.degrees(pn.line_angle[m]))
    csv = (
        _write_csv(out / "spirals_lines.csv", lines),
        _write_csv(out / "spirals_paths.csv", {k: np.concatenate(v) for k, v in path_rows.items()}),
        _write_csv(out / "spirals_line_angle.csv", {k: np.concatenate(v) for k, v in angle.items()}),
    )
    fig7 = d.panels[0]
    head = Headline(
        f"slope a of the sliding line (Eq. 24, J_c contour, paper's model) at theta = "
        f"{math.degrees(fig7.target.theta):g} deg",
        fig7.slopes["paper"],
        "",
        PAPER_SLOPE_FIG7,
        f"physical model {fig7.slopes['physical']:.4f}; J_d (Eq. 23) {fig7.tangents['paper']:.4f}; "
        f"line to path angle {math.degrees(float(np.mean(fig7.line_angle['paper']))):.3f} deg (Eq. 10)",
    )
    return FigureOutput("spirals", png, csv, head)


# -- Fig. 10-12 -------------------------------------------------------------------------------------
def _user(pose) -> str:
    x, y, th = pose.to_user() if hasattr(pose, "to_user") else pose
    return f"[{x:.2f} um, {y:.2f} um, {th:.3f} deg]"


def _paper_pose(paper: dict[str, Any] | None, row: str) -> list[float] | None:
    if paper is None or row not in paper:
        return None
    return list(paper[row]["mean"])


def write_fig10(d: data_mod.MicroscopeFrames, out_dir: Path | str) -> FigureOutput:
    """Fig. 10: microscope images at the start and end of each run; the
    stage's centre lines at the start (red) and end (blue), dotted."""
    out = _out(out_dir)
    plt = _pyplot()
    cam = d.camera
    n = max(1, len(d.runs))
    fig, ax = plt.subplots(n, 2, figsize=(11, 5.6 * n), squeeze=False)
    rows: dict[str, list] = {
        c: []
        for c in (
            "run",
            "frame",
            "x_um",
            "y_um",
            "theta_deg",
            "image_x_um",
            "image_y_um",
            "image_theta_deg",
            "core_col_px",
            "core_row_px",
        )
    }
    bar_px = 500e-6 / cam.m_per_px
    for i, r in enumerate(d.runs):
        for j, (which, fr) in enumerate((("start", r.start), ("end", r.end))):
            a = ax[i, j]
            a.imshow(fr.image, interpolation="nearest")
            shown = [("start", r.start, "r")] + ([("end", r.end, "b")] if which == "end" else [])
            for lab, f, c in shown:
                for q, line in enumerate(f.centre_lines_px):
                    a.plot(
                        line[:, 0],
                        line[:, 1],
                        ls=":",
                        color=c,
                        lw=1.8,
                        label=f"centre lines at the {lab}" if q == 0 else None,
                    )
            a.plot(*fr.core_px, "+", color="y", ms=12, mew=2, label="O (tissue core centre)")
            a.plot([20, 20 + bar_px], [cam.height_px - 20] * 2, "w-", lw=4)
            a.text(20 + bar_px / 2, cam.height_px - 30, "500 um", color="w", ha="center", fontsize=9)
            a.set(xlim=(-0.5, cam.width_px - 0.5), ylim=(cam.height_px - 0.5, -0.5))
            a.set(xlabel="image column (px)", ylabel="image row (px)")
            meas = fr.measured.to_user()
            a.set_title(
                f"{r.label}: {which}\ntrue {_user(fr.pose)}\nimage {_user(meas)}",
                fontsize=9,
            )
            a.legend(fontsize=7, loc="upper right")
            rows["run"].append(r.label)
            rows["frame"].append(which)
            for key, v in zip(("x_um", "y_um", "theta_deg"), fr.pose.to_user()):
                rows[key].append(v)
            for key, v in zip(("image_x_um", "image_y_um", "image_theta_deg"), meas):
                rows[key].append(v)
            rows["core_col_px"].append(float(fr.core_px[0]))
            rows["core_row_px"].append(float(fr.core_px[1]))
    fig.suptitle(
        f"Fig. 10: simulated microscope ({cam.um_per_px:.2f} um/px, "
        f"{cam.field_of_view[0] * 1e3:.2f} mm field) "
        "at the start and end of each run"
    )
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (5.6 * n)))  # room for the suptitle
    png = _save(fig, out, "fig10")
    csv = (_write_csv(out / "fig10_frames.csv", rows),)
    if d.runs:
        first = d.runs[0]
        paper_i = _paper_pose(first.paper, "paper_I")
        head = Headline(
            f"theta at the end measured from the image ({first.label})",
            float(first.end.measured.to_user()[2]),
            "deg",
            None if paper_i is None else paper_i[2],
            f"target {first.target.to_user()[2]:g} deg; paper: Table II row I"
            + (f" of {first.paper['experiment']}" if first.paper else " (no experiment with this target)"),
        )
    else:
        head = Headline("theta at the end measured from the image", math.nan, "deg", None, "no runs")
    return FigureOutput("fig10", png, csv, head)


def write_fig11(d: data_mod.CoreTraces, out_dir: Path | str) -> FigureOutput:
    """Fig. 11: the trace of the tissue core (O) in the image, per target:
    the whole trace (it may leave the field of view) and the field itself."""
    from matplotlib.patches import Rectangle

    out = _out(out_dir)
    plt = _pyplot()
    cam = d.camera
    groups: dict[tuple[float, ...], list[data_mod.CoreTrace]] = {}
    for tr in d.traces:
        groups.setdefault(tuple(np.round(tr.target.as_array(), 12)), []).append(tr)
    n = max(1, len(groups))
    fig, ax = plt.subplots(n, 2, figsize=(12, 5.8 * n), squeeze=False)
    colours: dict[str, str] = {}
    for i, traces in enumerate(groups.values()):
        for j in range(2):
            a = ax[i, j]
            for tr in traces:
                c = colours.setdefault(tr.controller, f"C{len(colours)}")
                a.plot(tr.px[:, 0], tr.px[:, 1], "-", color=c, lw=1, alpha=0.8, label=f"{tr.controller}")
                a.plot(*tr.final_px, "x", color=c, ms=9, mew=2)
            t0 = traces[0]
            a.plot(*t0.px[0], "ko", mfc="none", ms=10, label="start")
            a.plot(*t0.target_px, "r*", ms=14, label="target")
            a.add_patch(
                Rectangle((-0.5, -0.5), cam.width_px, cam.height_px, fill=False, ec="k", lw=1.5, ls="--")
            )
            if j == 1:
                a.set(xlim=(-0.5, cam.width_px - 0.5), ylim=(cam.height_px - 0.5, -0.5))
                view = f"field of view ({cam.width_px} x {cam.height_px} px)"
            else:
                a.invert_yaxis()
                view = "whole trace (dashed: field of view)"
            a.set_aspect("equal", adjustable="datalim" if j == 0 else "box")
            tgt = t0.target.to_user()
            a.set(
                xlabel="image column (px)",
                ylabel="image row (px)",
                title=f"target [{tgt[0]:g} um, {tgt[1]:g} um, {tgt[2]:g} deg]: {view}",
            )
            handles, labels = a.get_legend_handles_labels()
            uniq = dict(zip(labels, handles))
            a.legend(uniq.values(), uniq.keys(), fontsize=8, loc="best")
    fig.suptitle(f"Fig. 11: trace of the tissue core in the image ({cam.um_per_px:.2f} um/px; x: end of run)")
    fig.tight_layout()
    png = _save(fig, out, "fig11")
    cols: dict[str, list] = {
        c: [] for c in ("run", "controller", "t_s", "col_px", "row_px", "step", "in_view")
    }
    for tr in d.traces:
        m = len(tr.t)
        cols["run"].append(np.full(m, tr.label))
        cols["controller"].append(np.full(m, tr.controller))
        cols["t_s"].append(tr.t)
        cols["col_px"].append(tr.px[:, 0])
        cols["row_px"].append(tr.px[:, 1])
        cols["step"].append(tr.step)
        cols["in_view"].append(tr.in_view)
    csv = (_write_csv(out / "fig11_trace.csv", {k: np.concatenate(v) if v else [] for k, v in cols.items()}),)
    if d.traces:
        tr = d.traces[0]
        paper_i = _paper_pose(tr.paper, "paper_I")
        theirs = None
        if paper_i is not None and tr.paper is not None:
            theirs = math.hypot(paper_i[0] - tr.paper["D"][0], paper_i[1] - tr.paper["D"][1])
        head = Headline(
            f"distance of the core's end from the target ({tr.label})",
            float(np.hypot(*tr.final_error) * 1e6),
            "um",
            theirs,
            f"core in the field of view {100 * tr.in_view.mean():.0f} % of the run; "
            "paper: |I - D| of Table II",
        )
    else:
        head = Headline("distance of the core's end from the target", math.nan, "um", None, "no runs")
    return FigureOutput("fig11", png, csv, head)


def write_fig12(d: data_mod.ErrorTraces, out_dir: Path | str) -> FigureOutput:
    """Fig. 12: the measured tracking errors e_x, e_y, e_theta and the inputs
    u1, u2 against time, one panel per quantity, one colour per set of runs;
    dashed: the paper's final error (Table II, M - D)."""
    out = _out(out_dir)
    plt = _pyplot()
    fig, ax = plt.subplots(5, 1, figsize=(11, 15), sharex=True)
    quantities = (
        ("e_x (um)", lambda tr: tr.error[:, 0] * 1e6, 1.0),
        ("e_y (um)", lambda tr: tr.error[:, 1] * 1e6, 1.0),
        ("e_theta (deg)", lambda tr: np.degrees(tr.error[:, 2]), 1e-3),
        ("u1 = xdot_Q (um/s)", lambda tr: tr.u[:, 0] * 1e6, 1.0),
        ("u2 = ydot_P (um/s)", lambda tr: tr.u[:, 1] * 1e6, 1.0),
    )
    paper_err = None
    for k, (name, traces) in enumerate(d.sets.items()):
        c = f"C{k}"
        for q, (label, fn, lin) in enumerate(quantities):
            a = ax[q]
            for n_run, tr in enumerate(traces):
                a.plot(tr.t, fn(tr), color=c, lw=1, alpha=0.8, label=name if n_run == 0 else None)
            a.set_yscale("symlog", linthresh=lin)
            a.set_ylabel(label)
        for tr in traces:
            if paper_err is None and tr.paper is not None and "paper_M" in tr.paper:
                paper_err = np.array(tr.paper["D"]) - np.array(tr.paper["paper_M"]["mean"])
    if paper_err is not None:
        for q in range(3):
            ax[q].axhline(
                paper_err[q], color="k", ls="--", lw=1, label=f"paper, final D - M: {paper_err[q]:+.2f}"
            )
    for a in ax:
        a.axhline(0.0, color="grey", lw=0.5)
        a.legend(fontsize=8, loc="upper right")
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    first = next((trs[0] for trs in d.sets.values() if trs), None)
    tgt = first.target.to_user() if first is not None else [math.nan] * 3
    ax[0].set_title(
        f"target [{tgt[0]:g} um, {tgt[1]:g} um, {tgt[2]:g} deg]: "
        "errors from the sensors (target - measured), "
        "inputs as commanded (symlog scale)",
        fontsize=10,
    )
    fig.suptitle("Fig. 12: tracking errors and control inputs")
    fig.tight_layout()
    png = _save(fig, out, "fig12")
    cols: dict[str, list] = {
        c: []
        for c in (
            "set",
            "run",
            "t_s",
            "step",
            "e_x_um",
            "e_y_um",
            "e_theta_deg",
            "true_e_x_um",
            "true_e_y_um",
            "true_e_theta_deg",
            "u1_um_s",
            "u2_um_s",
        )
    }
    for name, traces in d.sets.items():
        for tr in traces:
            m = len(tr.t)
            cols["set"].append(np.full(m, name))
            cols["run"].append(np.full(m, tr.label))
            cols["t_s"].append(tr.t)
            cols["step"].append(tr.step)
            for key, e in (("e", tr.error), ("true_e", tr.true_error)):
                cols[f"{key}_x_um"].append(e[:, 0] * 1e6)
                cols[f"{key}_y_um"].append(e[:, 1] * 1e6)
                cols[f"{key}_theta_deg"].append(np.degrees(e[:, 2]))
            cols["u1_um_s"].append(tr.u[:, 0] * 1e6)
            cols["u2_um_s"].append(tr.u[:, 1] * 1e6)
    csv = (
        _write_csv(out / "fig12_traces.csv", {k: np.concatenate(v) if v else [] for k, v in cols.items()}),
    )
    if first is not None:
        theirs = None if paper_err is None else float(math.hypot(paper_err[0], paper_err[1]))
        head = Headline(
            f"final position error |(e_x, e_y)| by ground truth ({first.label})",
            float(np.hypot(*first.final_error[:2]) * 1e6),
            "um",
            theirs,
            f"{first.reason}; final e_theta {math.degrees(first.final_error[2]):+.4f} deg; "
            "paper: |D - M| of Table II",
        )
    else:
        head = Headline("final position error", math.nan, "um", None, "no runs")
    return FigureOutput("fig12", png, csv, head)


FIGURE_WRITERS = {
    "fig8": write_fig8,
    "workspace": write_workspace,
    "controllability": write_controllability,
    "mismatch": write_mismatch,
    "spirals": write_spirals,
    "fig10": write_fig10,
    "fig11": write_fig11,
    "fig12": write_fig12,
}
"""NAME -> writer; each takes the matching ``study.paper`` data and an out dir."""

"""Robustness maps of a sweep: where each controller stops converging.

For every pair of swept parameters, one figure: a row per (controller,
experiment), two heat maps per row, the success rate (converged trials over
all trials at that point, pooled over any other parameters) and the median
final position error by ground truth, sqrt(e_x^2 + e_y^2) [um, log colour
scale], with the 50 % success contour drawn on both (the boundary). Each
cell prints its value and its trial count; a cell where no trial converged
is hatched grey on the error panel, not coloured (its error is a failure's,
not a precision), and the error colour scale spans the coloured cells and
at least one decade. A sweep of one parameter draws strips. Random
(non-grid) samples are drawn as scatter plots coloured the same way, a trial
that did not converge as a grey cross on the error panel. Reads rows; runs
nothing.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from .figures import _pyplot, save_png

__all__ = ["draw_maps", "map_data"]


def _error_um(r: dict[str, Any]) -> float:
    return math.hypot(r["error_true_x_um"], r["error_true_y_um"])


def map_data(rows: list[dict[str, Any]], px: str, py: str | None) -> dict[tuple[str, str], dict[str, Any]]:
    """Per (controller, experiment): the grid values of ``px`` (and ``py``), and on
    that grid, shape (len(ys), len(xs)): success rate, median error [um], trial
    count, where no trial converged, and the errors coloured (NaN there)."""
    out: dict[tuple[str, str], dict[str, Any]] = {}
    groups = sorted({(r["controller"], r["experiment"]) for r in rows})
    for key in groups:
        sel = [r for r in rows if (r["controller"], r["experiment"]) == key]
        xs = sorted({r[px] for r in sel})
        ys = sorted({r[py] for r in sel}) if py else [None]
        rate = np.full((len(ys), len(xs)), np.nan)
        err = np.full((len(ys), len(xs)), np.nan)
        count = np.zeros((len(ys), len(xs)), int)
        for (j, y), (i, x) in itertools.product(enumerate(ys), enumerate(xs)):
            cell = [r for r in sel if r[px] == x and (py is None or r[py] == y)]
            if cell:
                count[j, i] = len(cell)
                rate[j, i] = np.mean([bool(r["converged"]) for r in cell])
                err[j, i] = float(np.median([_error_um(r) for r in cell]))
        none = (count > 0) & (rate == 0)  # no trial converged: hatched, its error not coloured
        shown = np.where(none, np.nan, err)
        out[key] = {
            "x": xs,
            "y": ys,
            "rate": rate,
            "error_um": err,
            "count": count,
            "none_converged": none,
            "error_shown_um": shown,
        }
    return out


def _error_norm(values: np.ndarray) -> Any:
    """A log colour scale over the finite ``values`` [um], at least one decade wide."""
    from matplotlib.colors import LogNorm

    v = values[np.isfinite(values)]
    lo = max(float(v.min()), 1e-3) if v.size else 1e-3
    hi = max(float(v.max()) if v.size else lo, 10 * lo)
    return LogNorm(vmin=lo, vmax=hi)


def _label(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def draw_maps(
    rows: list[dict[str, Any]], params: list[str], out_dir: Path, grid: bool = True, prefix: str = "map_"
) -> list[Path]:
    """One PNG per pair of ``params`` (``<prefix><a>__<b>.png``); returns the paths."""
    from matplotlib.patches import Rectangle

    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    pairs: list[tuple[str, str | None]] = list(itertools.combinations(params, 2)) or [(params[0], None)]
    paths = []
    for px, py in pairs:
        data = map_data(rows, px, py)
        fig, axes = plt.subplots(len(data), 2, figsize=(11, 3.6 * len(data)), squeeze=False)
        for row_ax, ((ctl, exp), d) in zip(axes, data.items()):
            xs, ys = d["x"], d["y"]
            none, err = d["none_converged"], d["error_shown_um"]
            for ax, field, title, kw in (
                (row_ax[0], "rate", "success rate", {"vmin": 0.0, "vmax": 1.0, "cmap": "RdYlGn"}),
                (
                    row_ax[1],
                    "error_um",
                    "median final error (um, ground truth; hatched: none converged)",
                    {"norm": _error_norm(err if grid else np.array([])), "cmap": "viridis_r"},
                ),
            ):
                if grid:
                    shown = d["rate"] if field == "rate" else np.ma.masked_invalid(err)
                    im = ax.imshow(shown, origin="lower", aspect="auto", **kw)
                    ax.set_xticks(range(len(xs)), [_label(v) for v in xs])
                    if py:
                        ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
                    else:
                        ax.set_yticks([])
                    if (
                        py
                        and d["rate"].shape[0] > 1
                        and d["rate"].shape[1] > 1
                        and np.isfinite(d["rate"]).all()
                    ):
                        ax.contour(d["rate"], levels=[0.5], colors="k", linewidths=1.5)
                    for (j, i), n in np.ndenumerate(d["count"]):
                        if not n:
                            continue
                        if field == "error_um" and none[j, i]:
                            ax.add_patch(
                                Rectangle(
                                    (i - 0.5, j - 0.5),
                                    1,
                                    1,
                                    facecolor="0.85",
                                    edgecolor="0.5",
                                    hatch="///",
                                    lw=0,
                                )
                            )
                            text = "none\nconverged"
                        elif field == "rate":
                            text = f"{d['rate'][j, i]:.0%}"
                        else:
                            text = f"{d['error_um'][j, i]:.2g}"
                        ax.text(i, j, f"{text}\nn={n}", ha="center", va="center", fontsize=7)
                else:
                    sel = [r for r in rows if (r["controller"], r["experiment"]) == (ctl, exp)]
                    xv = [r[px] for r in sel]
                    yv = [r[py] for r in sel] if py else list(np.zeros(len(sel)))
                    if field == "rate":
                        im = ax.scatter(xv, yv, c=[float(r["converged"]) for r in sel], s=30, **kw)
                    else:
                        ok = [k for k, r in enumerate(sel) if r["converged"]]
                        bad = [k for k, r in enumerate(sel) if not r["converged"]]
                        vals = np.array([max(_error_um(sel[k]), 1e-3) for k in ok])
                        kw = {**kw, "norm": _error_norm(vals)}
                        im = ax.scatter([xv[k] for k in ok], [yv[k] for k in ok], c=vals, s=30, **kw)
                        if bad:
                            ax.scatter(
                                [xv[k] for k in bad],
                                [yv[k] for k in bad],
                                marker="x",
                                c="0.5",
                                s=30,
                                label="did not converge",
                            )
                            ax.legend(loc="best", fontsize=7)
                fig.colorbar(im, ax=ax, shrink=0.9)
                ax.set(xlabel=px, ylabel=py or "", title=f"{ctl}, {exp}: {title}")
                ax.title.set_fontsize(9)
        fig.suptitle(
            f"Robustness map: {px}" + (f" x {py}" if py else "") + " (black line: 50 % of trials converge)"
        )
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / (3.6 * len(data))))  # room for the suptitle
        path = out_dir / (f"{prefix}{px}__{py}.png" if py else f"{prefix}{px}.png")
        paths.append(save_png(fig, path, dpi=100))
    return paths

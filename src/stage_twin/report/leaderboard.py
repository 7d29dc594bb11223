"""The leaderboard of a robustness suite: statistics of its rows, written and drawn.

Reads the rows of a suite folder (``study.sweep.load_sweep``); runs nothing.
Per controller and condition: the success rate (converged trials over all
trials) with its 95 % Wilson score interval (``scipy.stats.binomtest``),
the median and 95th percentile over every trial of the final error by
ground truth (position sqrt(e_x^2 + e_y^2) [um], |e_theta| [deg]), the
median settle time of the converged trials [s], and how the trials ended
(the loop's ``outcome``, counted). The leaderboard has one row a controller:
its success over every trial of the suite, pooled, with its interval, and
its worst condition (lowest success rate). ``condition_map`` draws success
per condition and run; cells where no trial converged are hatched grey.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LEADERBOARD_FILES",
    "condition_map",
    "condition_stats",
    "format_conditions",
    "format_leaderboard",
    "leaderboard",
    "wilson",
    "write_leaderboard",
]

LEADERBOARD_FILES = ("leaderboard.md", "leaderboard.csv", "conditions.csv", "map_conditions.png")


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials (no continuity correction)."""
    from scipy.stats import binomtest

    if n == 0:
        return (math.nan, math.nan)
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def _pos_um(r: dict[str, Any]) -> float:
    return math.hypot(r["error_true_x_um"], r["error_true_y_um"])


def _summary(sel: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(sel)
    k = sum(bool(r["converged"]) for r in sel)
    lo, hi = wilson(k, n)
    pos = np.array([_pos_um(r) for r in sel])
    rot = np.array([abs(r["error_true_theta_deg"]) for r in sel])
    settle = [r["settle_time_s"] for r in sel if r["converged"] and r["settle_time_s"] is not None]
    return {
        "trials": n,
        "converged": k,
        "rate": k / n if n else math.nan,
        "ci_low": lo,
        "ci_high": hi,
        "median_error_um": float(np.median(pos)) if n else math.nan,
        "p95_error_um": float(np.percentile(pos, 95)) if n else math.nan,
        "median_error_deg": float(np.median(rot)) if n else math.nan,
        "p95_error_deg": float(np.percentile(rot, 95)) if n else math.nan,
        "median_settle_s": float(np.median(settle)) if settle else math.nan,
        "outcomes": dict(Counter(r["outcome"] for r in sel).most_common()),
    }


def _order(rows: list[dict[str, Any]], key: str) -> list[str]:
    """Values of ``key`` in the order of the case ids (the suite's order)."""
    seen: dict[str, None] = {}
    for r in sorted(rows, key=lambda r: r["case_id"]):
        seen.setdefault(r[key], None)
    return list(seen)


def condition_stats(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One dict per (controller, condition) present in ``rows``, in suite order."""
    out = []
    for ctl in _order(rows, "controller"):
        for cond in _order(rows, "condition"):
            sel = [r for r in rows if r["controller"] == ctl and r["condition"] == cond]
            if sel:
                out.append({"controller": ctl, "condition": cond, **_summary(sel)})
    return out


def leaderboard(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One dict per controller: pooled success with its interval and its worst
    condition; best first (by success rate, then the interval's lower end)."""
    stats = condition_stats(rows)
    board = []
    for ctl in _order(rows, "controller"):
        sel = [r for r in rows if r["controller"] == ctl]
        mine = [s for s in stats if s["controller"] == ctl]
        worst = min(mine, key=lambda s: (s["rate"], s["ci_low"]))
        board.append(
            {
                "controller": ctl,
                **_summary(sel),
                "worst_condition": worst["condition"],
                "worst_converged": worst["converged"],
                "worst_trials": worst["trials"],
                "worst_rate": worst["rate"],
            }
        )
    return sorted(board, key=lambda b: (-b["rate"], -b["ci_low"]))


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100 * v:.1f} %"


def _g(v: float, digits: int = 3) -> str:
    return "-" if math.isnan(v) else f"{v:.{digits}g}"


def format_leaderboard(board: list[dict[str, Any]]) -> str:
    """The leaderboard as a Markdown table (printed as is, and in leaderboard.md)."""
    lines = [
        "| rank | controller | success | 95 % CI (Wilson) | median / p95 error (um) | worst condition |",
        "|---|---|---|---|---|---|",
    ]
    for i, b in enumerate(board, 1):
        lines.append(
            f"| {i} | {b['controller']} | {b['converged']}/{b['trials']} = {_pct(b['rate'])} | "
            f"{_pct(b['ci_low'])} - {_pct(b['ci_high'])} | {_g(b['median_error_um'])} / "
            f"{_g(b['p95_error_um'])} | {b['worst_condition']} "
            f"({b['worst_converged']}/{b['worst_trials']} = {_pct(b['worst_rate'])}) |"
        )
    return "\n".join(lines)


def _outcomes(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items())


def format_conditions(stats: list[dict[str, Any]]) -> str:
    """Per controller and condition, as a Markdown table."""
    lines = [
        "| controller | condition | success | 95 % CI | median / p95 error (um) | "
        "median / p95 error (deg) | median settle (s) | how the trials ended |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in stats:
        lines.append(
            f"| {s['controller']} | {s['condition']} | {s['converged']}/{s['trials']} = {_pct(s['rate'])} | "
            f"{_pct(s['ci_low'])} - {_pct(s['ci_high'])} | {_g(s['median_error_um'])} / "
            f"{_g(s['p95_error_um'])} | {_g(s['median_error_deg'])} / {_g(s['p95_error_deg'])} | "
            f"{_g(s['median_settle_s'])} | {_outcomes(s['outcomes'])} |"
        )
    return "\n".join(lines)


CSV_FIELDS = (
    "trials",
    "converged",
    "rate",
    "ci_low",
    "ci_high",
    "median_error_um",
    "p95_error_um",
    "median_error_deg",
    "p95_error_deg",
    "median_settle_s",
)


def write_leaderboard(rows: list[dict[str, Any]], out_dir: Path, title: str = "") -> dict[str, Path]:
    """leaderboard.md, leaderboard.csv, conditions.csv (and map_conditions.png) in
    ``out_dir``, each written atomically; returns the paths by name."""
    from ..files import atomic_path, atomic_write

    out_dir = Path(out_dir)
    board = leaderboard(rows)
    stats = condition_stats(rows)
    md = [f"# Leaderboard{': ' + title if title else ''}", "", format_leaderboard(board), ""]
    md += [
        "Success: trials that met the loop's settle test, pooled over every trial of the suite; "
        "the interval is the 95 % Wilson score interval. Errors by ground truth over every trial.",
        "",
        "## Per condition",
        "",
        format_conditions(stats),
        "",
    ]
    paths = {"leaderboard.md": out_dir / "leaderboard.md"}
    atomic_write(paths["leaderboard.md"], "\n".join(md))
    for name, items, head in (
        ("leaderboard.csv", board, ["controller", *CSV_FIELDS, "worst_condition", "worst_rate", "outcomes"]),
        ("conditions.csv", stats, ["controller", "condition", *CSV_FIELDS, "outcomes"]),
    ):
        paths[name] = out_dir / name
        with atomic_path(paths[name]) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(head)
            for it in items:
                w.writerow([_outcomes(it[h]) if h == "outcomes" else it[h] for h in head])
    return paths


def condition_map(rows: list[dict[str, Any]], out: Path) -> Path:
    """Success rate per condition (rows) and run (columns), one panel a controller,
    pooled over any grid points; each cell prints converged/trials, and a cell
    where no trial converged is hatched grey."""
    from matplotlib.patches import Rectangle

    from .figures import _pyplot, save_png

    plt = _pyplot()
    ctls, conds, runs = _order(rows, "controller"), _order(rows, "condition"), _order(rows, "experiment")
    width = max(3.0, 1.6 + 0.45 * len(runs))
    fig, axes = plt.subplots(
        1,
        len(ctls),
        figsize=(width * len(ctls) + 1.0, 1.6 + 0.4 * len(conds)),
        squeeze=False,
        layout="constrained",
    )
    im = None
    for ax, ctl in zip(axes[0], ctls):
        rate = np.full((len(conds), len(runs)), np.nan)
        for (j, cond), (i, run) in itertools.product(enumerate(conds), enumerate(runs)):
            cell = [r for r in rows if (r["controller"], r["condition"], r["experiment"]) == (ctl, cond, run)]
            if not cell:
                continue
            k = sum(bool(r["converged"]) for r in cell)
            rate[j, i] = k / len(cell)
            if k == 0:
                ax.add_patch(
                    Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor="0.85", edgecolor="0.5", hatch="///", lw=0)
                )
            ax.text(i, j, f"{k}/{len(cell)}", ha="center", va="center", fontsize=6)
        shown = np.ma.masked_where(~(rate > 0), rate)  # nothing converged: hatched, not coloured
        im = ax.imshow(shown, origin="upper", aspect="auto", vmin=0.0, vmax=1.0, cmap="RdYlGn")
        ax.set_xticks(range(len(runs)), runs, rotation=90, fontsize=7)
        ax.set_yticks(range(len(conds)), conds, fontsize=7)
        ax.set_xlim(-0.5, len(runs) - 0.5)
        ax.set_ylim(len(conds) - 0.5, -0.5)
        ax.set_title(ctl, fontsize=9)
    if im is not None:
        fig.colorbar(im, ax=list(axes[0]), shrink=0.8, label="success (hatched: none converged)")
    fig.suptitle("Converged / trials per condition and run", fontsize=10)
    return save_png(fig, Path(out), dpi=110)

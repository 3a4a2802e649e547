"""Results of the thesis experiments as files: markdown tables, one JSON of all figures, PNG plots.

An experiment returns an :class:`ExperimentResult`; :func:`write_result`
writes ``experiment<N>.md``, ``experiment<N>.json`` and its plots into the
output folder. Accuracy cells carry the mean over repeated random draws with
its 95% confidence interval, and the single fixed-seed draw (the thesis's
protocol); the thesis's own number and our difference sit beside them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

#: Two-sided 95% quantiles of Student's t for 1..30 degrees of freedom (beyond: the normal 1.96).
_T95 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and half-width of its 95% confidence interval (Student's t; NaN for fewer than two values)."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float("nan")
    t = _T95[v.size - 2] if v.size - 1 <= len(_T95) else 1.96
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(v.size))


@dataclass
class Cell:
    """One setting of one model: accuracies of the fixed draw and the R random draws, and times (s).

    encode_s: time to encode the setting's support and query images;
    train_s / predict_s: mean head fit / predict time per draw.
    """

    fixed: float
    repeats: list[float]
    encode_s: float = float("nan")
    train_s: float = float("nan")
    predict_s: float = float("nan")

    @property
    def mean(self) -> float:
        return mean_ci95(self.repeats)[0] if self.repeats else self.fixed

    @property
    def ci95(self) -> float:
        return mean_ci95(self.repeats)[1] if self.repeats else float("nan")

    def as_dict(self) -> dict:
        d = asdict(self)
        d.update(mean=self.mean, ci95=self.ci95)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


@dataclass
class Table:
    """A markdown table: a title, column names (settings), and rows of (name, cells)."""

    title: str
    columns: list[str]
    rows: list[tuple[str, list[str]]] = field(default_factory=list)
    note: str = ""

    def markdown(self) -> str:
        head = f"| model | {' | '.join(self.columns)} |"
        sep = "|" + "---|" * (len(self.columns) + 1)
        lines = [f"### {self.title}", "", head, sep]
        lines += [f"| {name} | {' | '.join(cells)} |" for name, cells in self.rows]
        if self.note:
            lines += ["", self.note]
        return "\n".join(lines) + "\n"


@dataclass
class ExperimentResult:
    """Everything one experiment produced: tables, figures (JSON-able), plot files, notes."""

    number: int
    title: str
    command: str
    tables: list[Table] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0


def pct(x: float | None) -> str:
    """0.715 -> '71.5%'; missing -> ''."""
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def secs(x: float | None) -> str:
    """Seconds with a precision that suits their size."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return ""
    return f"{x:.2f} s" if x >= 0.1 else f"{1000 * x:.1f} ms"


def cell_text(cell: Cell) -> str:
    """'mean ± ci (fixed x)' of one cell."""
    if not cell.repeats:
        return pct(cell.fixed)
    ci = "" if math.isnan(cell.ci95) else f" ± {100 * cell.ci95:.1f}"
    return f"{pct(cell.mean)}{ci} (fixed {pct(cell.fixed)})"


def comparison_rows(
    name: str,
    cells: dict[str, Cell],
    columns: Sequence[str],
    thesis: dict[str, float] | None = None,
    thesis_name: str = "thesis",
    times: bool = True,
) -> list[tuple[str, list[str]]]:
    """Rows for one model: ours, then (when given) the thesis's row and ours minus the thesis (points)."""
    rows = [(name, [cell_text(cells[c]) if c in cells else "" for c in columns])]
    if thesis:
        rows.append((thesis_name, [pct(thesis.get(c)) for c in columns]))
        diffs = []
        for c in columns:
            if c in cells and thesis.get(c) is not None:
                diffs.append(f"{100 * (cells[c].mean - thesis[c]):+.1f} pt")
            else:
                diffs.append("")
        rows.append((f"difference ({name} − {thesis_name})", diffs))
    if times:
        rows.append((f"{name}: encode time", [secs(cells[c].encode_s) if c in cells else "" for c in columns]))
        rows.append((f"{name}: train time", [secs(cells[c].train_s) if c in cells else "" for c in columns]))
    return rows


def bar_plot(
    path: Path,
    title: str,
    columns: Sequence[str],
    series: Mapping[str, Mapping[str, Cell | float]],
    ylabel: str = "accuracy",
    error_bars: bool = True,
) -> Path:
    """Grouped bars per column, one bar per series; Cells get their 95% interval as error bars if asked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(
        figsize=(min(14.0, max(6.0, (1.1 if len(columns) <= 8 else 0.6) * len(columns) + 2)), 3.6), dpi=90
    )
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(columns))
    for i, (name, values) in enumerate(series.items()):
        heights, errs = [], []
        for c in columns:
            v = values.get(c)
            if isinstance(v, Cell):
                heights.append(v.mean)
                errs.append(0.0 if math.isnan(v.ci95) or not error_bars else v.ci95)
            else:
                heights.append(float("nan") if v is None else float(v))
                errs.append(0.0)
        ax.bar(x + (i - (len(series) - 1) / 2) * width, heights, width, yerr=errs, capsize=2, label=name)
    many = len(columns) > 8
    ax.set_xticks(x, list(columns), rotation=30 if many else 0, ha="right" if many else "center", fontsize=8)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.12 if not many else -0.25), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")  # the legend sits below the axes
    plt.close(fig)
    return path


def _jsonable(obj: object) -> object:
    if isinstance(obj, Cell):
        return obj.as_dict()
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return None if math.isnan(f) else f
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def result_markdown(result: ExperimentResult) -> str:
    """The experiment's markdown: title, command, notes, tables, plots."""
    parts = [
        f"## Experiment {result.number}: {result.title}",
        "",
        f"Command: `{result.command}` ({result.seconds:.0f} s)",
        "",
    ]
    parts += [f"- {n}" for n in result.notes]
    if result.notes:
        parts.append("")
    for t in result.tables:
        parts += [t.markdown()]
    for p in result.plots:
        parts += [f"![{Path(p).stem}]({Path(p).name})", ""]
    return "\n".join(parts)


def write_result(result: ExperimentResult, out: Path) -> dict[str, Path]:
    """Write experiment<N>.md and experiment<N>.json into out (plots are already there); return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    md = out / f"experiment{result.number}.md"
    js = out / f"experiment{result.number}.json"
    md.write_text(result_markdown(result), encoding="utf-8")
    payload = {
        "number": result.number,
        "title": result.title,
        "command": result.command,
        "seconds": result.seconds,
        "notes": result.notes,
        "plots": [Path(p).name for p in result.plots],
        "tables": [{"title": t.title, "columns": t.columns, "rows": t.rows, "note": t.note} for t in result.tables],
        "figures": _jsonable(result.figures),
    }
    js.write_text(json.dumps(payload, indent=1, ensure_ascii=False), encoding="utf-8")
    return {"markdown": md, "json": js}

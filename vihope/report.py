"""Report helpers: mean ± CI strings, Markdown tables, binned statistics, PNG plots, atomic JSON.

Plots use matplotlib's Agg canvas directly (``matplotlib.figure.Figure``), so importing this module
neither selects a backend nor touches pyplot's global state.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from vihope.metrics import clustered_mean_ci95, mean_ci95

__all__ = ["format_mean_ci", "format_difference", "markdown_table", "binned_stats", "plot_binned", "plot_series",
           "write_json", "to_jsonable"]


def _fmt(value: float, digits: int) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def format_mean_ci(values: Sequence[float] | np.ndarray, scale: float = 1.0, digits: int = 3,
                   groups: Sequence | np.ndarray | None = None) -> str:
    """``"mean ± half-width"`` of the 95 % CI of ``values * scale``.

    ``groups`` (one label per value, e.g. its trajectory) gives the interval over groups
    (:func:`vihope.metrics.clustered_mean_ci95`); without it the values count as independent
    (:func:`vihope.metrics.mean_ci95`). Example: ``format_mean_ci([0.0019, 0.0020], scale=100)``
    gives cm. No values give ``"n/a"``; one value (or one group) gives ``"0.194 ± n/a"``.
    """
    if not isinstance(digits, int) or digits < 0:
        raise ValueError(f"digits must be an integer >= 0, got {digits!r}")
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return "n/a"
    if groups is None:
        mean, half = mean_ci95(v * scale)
    else:
        mean, half, _ = clustered_mean_ci95(v * scale, np.asarray(groups).ravel())
    return f"{_fmt(mean, digits)} ± {_fmt(half, digits)}"


def format_difference(mean: float, half_width: float, digits: int = 3) -> str:
    """``"+1.234 ± 0.567"``: a paired difference (always signed) and its 95 % half-width."""
    return f"{mean:+.{digits}f} ± {half_width:.{digits}f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub Markdown table (ends with a newline); ``|`` in cells is escaped.

    Raises ``ValueError`` when a row's length differs from the header's.
    """
    if not header:
        raise ValueError("header is empty: give at least one column name")
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"row {i} has {len(row)} cells, expected {len(header)} (one per header column)")

    def line(cells: Sequence[Any]) -> str:
        return "| " + " | ".join(str(c).replace("|", r"\|").replace("\n", " ") for c in cells) + " |"

    out = [line(header), "| " + " | ".join("---" for _ in header) + " |"]
    out += [line(r) for r in rows]
    return "\n".join(out) + "\n"


def binned_stats(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray,
                 edges: Sequence[float] | np.ndarray, groups: Sequence | np.ndarray | None = None) -> list[dict]:
    """Mean and 95 % CI half-width of ``y`` in bins of ``x``.

    Bins are ``[edges[i], edges[i+1])``, the last one closed; ``x`` outside ``[edges[0], edges[-1]]`` is
    left out. With ``groups`` (each value's trajectory), a bin's interval counts each trajectory in
    it once (:func:`vihope.metrics.clustered_mean_ci95`); without, every value counts as independent.
    Returns one dict per bin: ``lo``, ``hi``, ``n``, ``mean``, ``ci`` (nan where undefined), and with
    ``groups`` ``groups`` (trajectories in the bin).
    """
    xs = np.asarray(x, dtype=np.float64).ravel()
    ys = np.asarray(y, dtype=np.float64).ravel()
    e = np.asarray(edges, dtype=np.float64).ravel()
    if xs.shape != ys.shape:
        raise ValueError(f"x and y must have the same number of values, got {xs.size} and {ys.size}")
    g = None if groups is None else np.asarray(groups).ravel()
    if g is not None and g.shape != xs.shape:
        raise ValueError(f"groups must give one label per value: {xs.size} values, got {g.size} labels")
    if e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
        raise ValueError(f"edges must be >= 2 finite, strictly increasing values, got {e.tolist()}")
    out = []
    for i in range(e.size - 1):
        lo, hi = float(e[i]), float(e[i + 1])
        last = i == e.size - 2
        sel = (xs >= lo) & ((xs <= hi) if last else (xs < hi))
        if g is None:
            mean, ci = mean_ci95(ys[sel])
            out.append({"lo": lo, "hi": hi, "n": int(sel.sum()), "mean": mean, "ci": ci})
        else:
            mean, ci, n_groups = clustered_mean_ci95(ys[sel], g[sel])
            out.append({"lo": lo, "hi": hi, "n": int(sel.sum()), "mean": mean, "ci": ci, "groups": n_groups})
    return out


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(p, format="png", dpi=120)
    return p


def plot_binned(series: Mapping[str, list[dict]], xlabel: str, ylabel: str,
                path: str | os.PathLike) -> Path:
    """Line plot with 95 % CI error bars of :func:`binned_stats` outputs, one line per series (PNG).

    Empty bins are skipped; a bin's x is its centre. Returns the written path.
    """
    fig = Figure(figsize=(5.0, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    for label, bins in series.items():
        pts = [b for b in bins if b["n"] > 0 and math.isfinite(b["mean"])]
        if not pts:
            continue
        xc = [0.5 * (b["lo"] + b["hi"]) for b in pts]
        ci = [b["ci"] if math.isfinite(b["ci"]) else 0.0 for b in pts]
        ax.errorbar(xc, [b["mean"] for b in pts], yerr=ci, marker="o", capsize=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_series(t: Sequence[float] | np.ndarray, series: Mapping[str, np.ndarray], xlabel: str, ylabel: str,
                path: str | os.PathLike) -> Path:
    """Line plot of each ``series[name]`` ``(T,)`` against ``t`` ``(T,)`` (PNG); returns the path."""
    tt = np.asarray(t, dtype=np.float64).ravel()
    fig = Figure(figsize=(6.0, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    for label, values in series.items():
        v = np.asarray(values, dtype=np.float64).ravel()
        if v.shape != tt.shape:
            raise ValueError(f"series {label!r} has {v.size} values, expected {tt.size} (one per t)")
        ax.plot(tt, v, label=label, linewidth=1.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def to_jsonable(obj: Any) -> Any:
    """``obj`` with NumPy scalars/arrays, tuples, paths and dataclasses turned into JSON types.

    Non-finite floats become ``None`` (JSON has no NaN/inf); dict keys become strings.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, str):
        return obj
    raise ValueError(f"cannot write a {type(obj).__name__} to JSON; convert it to numbers, strings, "
                     f"lists or dicts first")


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` (converted by :func:`to_jsonable`) as indented JSON, atomically; returns the path.

    The text goes to a temporary file in the same folder, which then replaces ``path``: a reader never
    sees a half-written file.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a report is meant to be read by others
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p

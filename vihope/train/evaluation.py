"""Evaluation of checkpoints on a split, in the paper's layout (Tables I and II, Figs. 4-6).

:func:`evaluate_checkpoint` gives per-sample scores of one model (plus a tactile-points sweep);
:func:`build_report` turns several of them into Markdown tables, a JSON summary and PNG plots.
"""

from __future__ import annotations

import os
import warnings
from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np

from vihope.checkpoint import load_model, resolve_checkpoint
from vihope.data.dataset import VisuoTactileDataset, outlier_radius_problem
from vihope.metrics import clustered_mean_ci95, paired_difference_ci95
from vihope.models import ModelConfig
from vihope.report import binned_stats, format_difference, format_mean_ci, markdown_table, plot_binned, write_json
from vihope.train.validate import predict_dataset, score_predictions

__all__ = ["display_name", "evaluate_checkpoint", "build_report", "OCCLUSION_EDGES", "DEFAULT_TACTILE_SWEEP"]

OCCLUSION_EDGES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
DEFAULT_TACTILE_SWEEP = (0, 10, 20, 40, 80)
_POSE_METRICS = (("position_cm", "Position Error (cm)"), ("angular_deg", "Angular Error (deg)"),
                 ("angular_sym_deg", "Angular-S (deg)"), ("add_cm", "ADD (cm)"), ("add_s_cm", "ADD-S (cm)"))
_CI_NOTE = ("± is the 95% CI over trajectories (frames of one trajectory are not independent: "
            "`vihope.metrics.clustered_mean_ci95`); the plots' bars too.")
_PAIRED_METRICS = (("position_cm", "Δ Position (cm)"), ("angular_sym_deg", "Δ Angular-S (deg)"),
                   ("add_s_cm", "Δ ADD-S (cm)"))
_NAMES = {"vihope": "ViHOPE", "vita": "ViTa-style", "densefusion": "DenseFusion-style",
          "voxel_cnn": "Watkins-Valls-style", "no_shape_completion": "No-Shape-Completion",
          "no_vis_gan": "No-Vis-GAN", "no_vis_mlp": "No-Vis-MLP", "no_tactile": "No-Tactile",
          "no_point_cloud": "No-Point-Cloud"}


def display_name(config: ModelConfig, table: str = "pose") -> str:
    """The paper's row name of a model (``table="shape"``: No-Tactile ViHOPE is "Vision Only")."""
    ablations = [a for a in ("no_shape_completion", "no_vis_gan", "no_vis_mlp", "no_tactile", "no_point_cloud")
                 if getattr(config, a)]
    if config.kind == "vihope" and ablations:
        if table == "shape" and ablations == ["no_tactile"]:
            return "Vision Only"
        return "+".join(_NAMES[a] for a in ablations)
    base = _NAMES[config.kind]
    return base + (" (no tactile)" if config.kind != "vihope" and config.no_tactile else "")


def evaluate_checkpoint(path: str | os.PathLike, data_root: str | os.PathLike, split: str = "test",
                        objects: Sequence[str] | None = None, batch_size: int = 64, max_samples: int | None = None,
                        tactile_sweep: Sequence[int] = DEFAULT_TACTILE_SWEEP) -> dict:
    """Per-sample scores of one checkpoint on a split.

    Returns:
        dict with ``name``, ``shape_name``, ``config`` (ModelConfig), ``object_names``, ``samples``
        (per-sample arrays: object_id, occlusion, tactile_count, traj_seed, frame_index, metrics) and
        ``tactile_sweep`` ({k: per-sample pose metrics with at most k tactile points}) for models that
        use tactile, with ``tactile_sweep_trajectory`` ({k: each of those samples' trajectory label}).
    """
    path = resolve_checkpoint(path)           # a shipped name ("no_vis_gan") or a file
    model, config, _, _ = load_model(path)
    kw = dict(objects=objects, use_depth=config.use_depth, use_tactile=config.use_tactile, voxel=config.voxel)
    ds = VisuoTactileDataset(data_root, split, compute_targets=config.predicts_shape, **kw)
    problem = outlier_radius_problem(ds, config.voxel.outlier_radius)
    if problem is not None:                # the checkpoint's gate would cut these objects' own points
        warnings.warn(f"{path}: {problem}; its scores on these objects are not what a suitable radius would give",
                      stacklevel=2)
    model_points = ds.library.model_points.numpy()
    pred = predict_dataset(model, ds, batch_size, max_samples)
    samples = {k: pred[k] for k in ("object_id", "occlusion", "tactile_count", "n_tactile", "traj_seed",
                                    "frame_index")}
    symmetries = ds.library.symmetries
    samples.update(score_predictions(pred, model_points, config.voxel.extent, symmetries))
    sweep: dict[int, dict[str, np.ndarray]] = {}
    sweep_trajectory: dict[int, np.ndarray] = {}
    if config.use_tactile and config.predicts_pose:
        for k in tactile_sweep:
            if k == 0 and not config.use_depth:
                continue  # no points left at all
            try:
                dk = VisuoTactileDataset(data_root, split, compute_targets=False, tactile_limit=int(k), **kw)
            except ValueError:
                continue
            pk = predict_dataset(model, dk, batch_size, max_samples)
            sweep[int(k)] = score_predictions(pk, model_points, config.voxel.extent, symmetries)
            sweep_trajectory[int(k)] = _trajectories(pk)
    return {"name": display_name(config), "shape_name": display_name(config, "shape"), "config": config,
            "object_names": ds.object_names, "samples": samples, "tactile_sweep": sweep,
            "tactile_sweep_trajectory": sweep_trajectory,
            "n_dropped": ds.n_dropped, "checkpoint": str(path)}


def _check(flag: bool) -> str:
    return "✓" if flag else ""


def build_report(results: Sequence[dict], out_dir: str | os.PathLike, split: str) -> str:
    """Write ``report.md``, ``results.json`` and PNG plots into ``out_dir``; returns the Markdown.

    Models that share a row name (two checkpoints of one model) are told apart by their
    checkpoint's folder and file name.
    """
    results = _with_unique_names(results)
    for r in results:                  # copies: each sample's trajectory label, computed once per method
        r["trajectory"] = _trajectories(r["samples"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# ViHOPE evaluation ({split} split)\n"]
    summary: dict = {"split": split, "methods": []}
    shape_rows = [[r["shape_name"], format_mean_ci(r["samples"]["iou"], groups=r["trajectory"]),
                   _finite_ci(r["samples"]["cd"], r["trajectory"])]
                  for r in results if "iou" in r["samples"]]
    if shape_rows:
        md += ["## Table I: shape completion\n", markdown_table(["Method", "IoU ↑", "CD ↓"], shape_rows),
               "CD: squared-L2 Chamfer distance between occupied voxel centres in the normalised frame; "
               "frames whose prediction is empty (CD = inf) are left out of the mean and counted. "
               f"{_CI_NOTE}\n"]
    pose = [r for r in results if "position_cm" in r["samples"]]
    if pose:
        rows = [[r["name"], "✓", _check(r["config"].use_depth), _check(r["config"].use_tactile)]
                + [format_mean_ci(r["samples"][k], groups=r["trajectory"]) if k in r["samples"] else "-"
                   for k, _ in _POSE_METRICS]
                for r in pose]
        md += ["## Table II: 6D pose (mean ± 95% CI)\n",
               markdown_table(["Method", "RGB", "point cloud", "tactile"] + [h for _, h in _POSE_METRICS], rows),
               "Angular-S: the angular error after folding the estimate onto its symmetry-equivalent nearest the "
               "truth (a can turned about its axis is not wrong; near-symmetric objects such as the mustard "
               "bottle keep the plain error, since their appearance tells the poses apart). "
               f"{_CI_NOTE}\n"]
        paired_md, summary["paired"] = _paired_section(pose)
        md += paired_md
        md += _per_object(pose)
        _plot_per_object(pose, out / "per_object.png")
        md.append("![per object](per_object.png)\n")
        series_pos = {r["name"]: binned_stats(r["samples"]["occlusion"], r["samples"]["position_cm"], OCCLUSION_EDGES,
                                             r["trajectory"])
                      for r in pose}
        series_ang = {r["name"]: binned_stats(r["samples"]["occlusion"], r["samples"]["angular_deg"], OCCLUSION_EDGES,
                                             r["trajectory"])
                      for r in pose}
        plot_binned(series_pos, "occlusion", "position error (cm)", out / "occlusion_position.png")
        plot_binned(series_ang, "occlusion", "angular error (deg)", out / "occlusion_angular.png")
        md += ["## Error against occlusion (Fig. 5)\n", _binned_table(series_pos, "position cm"),
               _binned_table(series_ang, "angular deg"),
               "![position](occlusion_position.png) ![angular](occlusion_angular.png)\n"]
        md += _tactile_section(pose, out)
        summary["occlusion"] = {"position_cm": series_pos, "angular_deg": series_ang}
    for r in results:
        s = r["samples"]
        entry = {"name": r["name"], "checkpoint": r["checkpoint"], "config": r["config"].to_dict(),
                 "n": int(len(s["object_id"])), "n_dropped": r["n_dropped"]}
        for k in ("iou", "cd") + tuple(k for k, _ in _POSE_METRICS):
            if k in s:
                ok = np.isfinite(s[k])
                mean, half, _ = clustered_mean_ci95(s[k][ok], r["trajectory"][ok])   # nan when nothing is finite
                entry[k] = {"mean": float(mean) if ok.any() else None,
                            "ci95": _finite_ci(s[k], r["trajectory"]),
                            "ci95_half": float(half) if np.isfinite(half) else None}
        entry["per_object"] = _per_object_numbers(r)
        entry["tactile_sweep"] = {str(k): {m: float(np.mean(v[m])) for m in v} for k, v in r["tactile_sweep"].items()}
        summary["methods"].append(entry)
    write_json(out / "results.json", summary)
    text = "\n".join(md)
    (out / "report.md").write_text(text)
    return text


def _with_unique_names(results: Sequence[dict]) -> list[dict]:
    """Copies of ``results`` whose repeated ``name`` / ``shape_name`` carry ``(folder/file)`` of the
    checkpoint, then ``#k`` if still repeated, so no table row or plotted series is merged."""
    results = [dict(r) for r in results]
    for key in ("name", "shape_name"):
        counts = Counter(r[key] for r in results)
        for r in results:
            if counts[r[key]] > 1:
                path = Path(r["checkpoint"])
                r[key] = f"{r[key]} ({path.parent.name}/{path.name})"
        counts, seen = Counter(r[key] for r in results), Counter()
        for r in results:
            if counts[r[key]] > 1:
                base = r[key]
                seen[base] += 1
                r[key] = f"{base} #{seen[base]}"
    return results


def _trajectories(samples: dict) -> np.ndarray:
    """``(N,)`` int64 label of each sample's trajectory (object and trajectory seed)."""
    return samples["object_id"].astype(np.int64) * (1 << 32) + samples["traj_seed"].astype(np.int64)


def frame_keys(samples: dict) -> list[tuple[int, int, int]]:
    """``(object_id, traj_seed, frame_index)`` of each sample (numpy arrays or tensors, as in
    :func:`evaluate_checkpoint`'s samples or a dataset batch): the same frame under any model, or
    through another sensor of the same seeds."""
    return list(zip(samples["object_id"].tolist(), samples["traj_seed"].tolist(), samples["frame_index"].tolist()))


def _paired_section(pose: Sequence[dict]) -> tuple[list[str], dict]:
    """Every pose method against the first one, on the frames both scored, clustered by trajectory."""
    if len(pose) < 2:
        return [], {}
    ref = pose[0]
    ref_index = {k: i for i, k in enumerate(frame_keys(ref["samples"]))}
    rows, out = [], {"reference": ref["name"]}
    for r in pose[1:]:
        s = r["samples"]
        pairs = np.array([(ref_index[k], i) for i, k in enumerate(frame_keys(s)) if k in ref_index],
                         dtype=np.int64).reshape(-1, 2)
        ia, ib = pairs[:, 0], pairs[:, 1]
        groups = _trajectories(s)[ib]
        entry, cells = {"frames": int(ib.size), "trajectories": int(np.unique(groups).size)}, []
        for m, _ in _PAIRED_METRICS:
            mean, half, _ = paired_difference_ci95(ref["samples"][m][ia], s[m][ib], groups)
            entry[m] = {"mean": mean, "ci95": half}
            cells.append(format_difference(mean, half))
        out[r["name"]] = entry
        rows.append([r["name"], str(entry["frames"]), str(entry["trajectories"])] + cells)
    md = [f"## Paired against {ref['name']} (by trajectory)\n",
          markdown_table(["Method", "frames", "trajectories"] + [h for _, h in _PAIRED_METRICS], rows),
          f"Each method's error minus {ref['name']}'s on the frames both scored: negative means lower error "
          f"than {ref['name']}. Frames of one trajectory are not independent, so each trajectory's mean "
          "difference counts as one sample, and ± is the 95% CI over trajectories. An interval that excludes 0 "
          "is a difference these trajectories show; pairing removes the spread that two methods share, so "
          "these intervals are narrower than the two rows' own.\n"]
    return md, out


def _per_object_numbers(r: dict) -> dict:
    s = r["samples"]
    res = {}
    for oid in np.unique(s["object_id"]):
        sel = s["object_id"] == oid
        res[r["object_names"][int(oid)]] = {k: float(np.mean(s[k][sel])) for k, _ in _POSE_METRICS + (("iou", ""),)
                                           if k in s} | {"n": int(sel.sum())}
    return res


def _per_object(pose: Sequence[dict]) -> list[str]:
    names = pose[0]["object_names"]
    keys = ("position_cm", "angular_deg", "angular_sym_deg", "add_s_cm")
    header = ["Object"] + [f"{r['name']} pos cm / ang deg / ang-S deg / ADD-S cm" for r in pose]
    rows = []
    for oid, name in enumerate(names):
        row = [name]
        for r in pose:
            s = r["samples"]
            sel = s["object_id"] == oid
            if not sel.any():
                row.append("-")
                continue
            row.append(" / ".join(f"{np.mean(s[k][sel]):.3f}" if k in s else "-" for k in keys))
        if any(c != "-" for c in row[1:]):
            rows.append(row)
    return ["## Per object (Fig. 4)\n", markdown_table(header, rows)]


def _plot_per_object(pose: Sequence[dict], path: Path) -> None:
    """Grouped bars of position and angular error per object (the paper's Fig. 4)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415 - plotting only here
    from matplotlib.figure import Figure  # noqa: PLC0415

    names = pose[0]["object_names"]
    fig = Figure(figsize=(max(6.0, 0.7 * len(names)), 5.0))
    width = 0.8 / len(pose)
    for row, (metric, label) in enumerate((("position_cm", "position error (cm)"),
                                           ("angular_deg", "angular error (deg)"))):
        ax = fig.add_subplot(2, 1, row + 1)
        for j, r in enumerate(pose):
            s = r["samples"]
            means = [float(np.mean(s[metric][s["object_id"] == o])) if np.any(s["object_id"] == o) else 0.0
                     for o in range(len(names))]
            ax.bar(np.arange(len(names)) + j * width, means, width, label=r["name"])
        ax.set_ylabel(label)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2)
        ax.set_xticklabels(names if row == 1 else [""] * len(names), rotation=30, ha="right", fontsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    fig.axes[0].legend(fontsize=8)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=110)


def _binned_table(series: dict, label: str) -> str:
    first = next(iter(series.values()))
    header = ["Method"] + [f"[{b['lo']:.1f}, {b['hi']:.1f}]" for b in first]
    rows = [[name] + [("-" if b["n"] == 0 else f"{b['mean']:.3f} (n={b['n']})") for b in bins]
            for name, bins in series.items()]
    return f"{label}:\n\n" + markdown_table(header, rows)


def _tactile_section(pose: Sequence[dict], out: Path) -> list[str]:
    swept = [r for r in pose if r["tactile_sweep"]]
    if not swept:
        return []
    md = ["## Error against tactile points (Fig. 6)\n"]
    for metric, label in (("position_cm", "position error (cm)"), ("angular_deg", "angular error (deg)")):
        series = {}
        for r in swept:
            ks = sorted(r["tactile_sweep"])
            series[r["name"]] = [{"lo": k - 0.5, "hi": k + 0.5, "n": len(r["tactile_sweep"][k][metric]),
                                  "mean": float(np.mean(r["tactile_sweep"][k][metric])),
                                  "ci": _sweep_ci(r, k, metric)} for k in ks]
        plot_binned(series, "max tactile points", label, out / f"tactile_{metric}.png")
        # budgets differ between models (no 0-point row without depth): one column per budget, "-" where absent
        budgets = sorted({int(b["lo"] + 0.5) for bins in series.values() for b in bins})
        header = ["Method"] + [f"≤{k}" for k in budgets]
        rows = []
        for n, bins in series.items():
            by_k = {int(b["lo"] + 0.5): b["mean"] for b in bins}
            rows.append([n] + [f"{by_k[k]:.3f}" if k in by_k else "-" for k in budgets])
        md += [f"{label}:\n", markdown_table(header, rows), f"![{metric}](tactile_{metric}.png)\n"]
    return md


def _finite_ci(values: np.ndarray, groups: np.ndarray) -> str:
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    text = format_mean_ci(v[ok], groups=groups[ok])
    return text if ok.all() else f"{text} ({int((~ok).sum())} empty)"


def _sweep_ci(result: dict, k: int, metric: str) -> float:
    """95 % half-width of ``metric`` at tactile budget ``k``, over trajectories."""
    values = np.asarray(result["tactile_sweep"][k][metric])
    return float(clustered_mean_ci95(values, result["tactile_sweep_trajectory"][k])[1])


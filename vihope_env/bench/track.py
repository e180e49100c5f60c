"""``vihope-bench track``: the tracking benchmark.

Records a suite's held-out trajectories once, runs every method on them raw and filtered, and
writes a report folder: ``report.md``, ``results.json`` and PNG plots (error vs occlusion, vs
number of tactile points, vs tactile point budget, over time).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vihope.filter import PoseFilterConfig, load_filter_config
from vihope.metrics import clustered_mean_ci95
from vihope.report import binned_stats, plot_binned, plot_series, write_json
from vihope_env.bench.provenance import runtime_info, trajectory_digests
from vihope_env.bench.rollout import record_trajectories
from vihope_env.bench.scoring import (FrameErrors, filter_effect, frame_errors, make_method, raw_estimates,
                                      run_on_trajectory, subsample_tactile, trajectory_labels)
from vihope_env.bench.suite import load_suite
from vihope_env.bench.track_report import FLIP_DEG, MIN_TRAJECTORIES_FOR_CI, render_report

__all__ = ["run_track", "add_track_command", "FLIP_DEG"]



def _model_points(names) -> dict[str, np.ndarray]:
    from vihope_env.objects.samples import object_samples
    from vihope_env.objects.spec import load_object

    return {n: object_samples(load_object(n)).model_points for n in names}


def _summary_of(errs: list[FrameErrors]) -> dict[str, Any]:
    """:func:`_summary` of the frames of several trajectories."""
    return _summary(FrameErrors.concat(errs), trajectory_labels(errs))


def _summary(e: FrameErrors, trajectory: np.ndarray) -> dict[str, Any]:
    """Means of the valid frames with 95% intervals over trajectories (``trajectory``: (T,) labels)."""
    v = e.valid
    out = {"frames": int(len(v)), "valid_rate": float(v.mean()) if len(v) else float("nan"),
           "latency_ms_median": float(np.median(e.latency_ms)) if len(v) else float("nan"),
           "trajectories": int(np.unique(trajectory[v]).size)}
    for key, scale in (("position", 100.0), ("angular", 1.0), ("angular_sym", 1.0), ("add", 100.0),
                       ("add_s", 100.0)):
        m, ci, n = clustered_mean_ci95(getattr(e, key)[v] * scale, trajectory[v])
        # an interval from one or two trajectories (t quantile 12.7 for two) says nothing: not reported
        out[key] = {"mean": m, "ci95": ci if n >= MIN_TRAJECTORIES_FOR_CI else float("nan")}
    # A flip: an error over FLIP_DEG that the object's declared symmetry does not excuse.
    out["flip_rate"] = float(np.mean(e.angular_sym[v] > FLIP_DEG)) if v.any() else float("nan")
    return out


def _filter_config(path: str | None, dt: float) -> PoseFilterConfig:
    """PoseFilterConfig from a JSON of its fields (:func:`vihope.filter.load_filter_config`); None = defaults."""
    return PoseFilterConfig(dt=dt) if path is None else load_filter_config(path, dt)


def _method_filter_path(spec) -> str:
    """The file of a method's own ``filter_config`` (relative paths are under ``assets/``)."""
    from vihope.resources import resource_path

    p = Path(spec.filter_config)
    return str(p if p.is_absolute() else resource_path("assets", spec.filter_config))


def run_track(suite_name: str, out_dir: str | Path, filter_config_path: str | None = None,
              progress: bool = True, sweeps: bool = True, methods: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the suite and write the report folder; returns the results dict (also in results.json).

    ``filter_config_path``: the JSON of PoseFilterConfig fields every method's filtered run uses,
    unless the method names its own ``filter_config`` in the suite (None = PoseFilterConfig defaults).
    ``sweeps=False`` runs the main table alone: the suite's first tactile resolution and no
    tactile-budget sweep (on the standard and full suites the sweeps cost several times the table).
    ``methods`` runs only the suite's methods of those names (None = all), on the same frames: a new
    release's rows beside an earlier run's other rows, without rerunning them.
    """
    from tqdm import tqdm

    from vihope_env.sim import SimConfig

    suite = load_suite(suite_name)
    if not sweeps:
        suite = dataclasses.replace(suite, tactile_resolutions=suite.tactile_resolutions[:1],
                                    tactile_point_budgets=())
    selected = None if methods is None else list(methods)
    if selected is not None:
        names = [spec.name for spec in suite.methods]
        unknown = [m for m in selected if m not in names]
        if unknown:
            raise ValueError(f"--method {unknown}: suite {suite.name} has no such method; choose from {names}")
        suite = dataclasses.replace(suite, methods=tuple(spec for spec in suite.methods if spec.name in selected))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    dt = SimConfig().timestep * SimConfig().n_substeps
    fcfg = _filter_config(filter_config_path, dt)
    model_pts = _model_points(suite.objects)
    estimators, skipped, method_fcfg, fcfg_source = {}, {}, {}, {}
    for spec in suite.methods:
        try:
            estimators[spec.name] = make_method(spec, suite.objects)
        except FileNotFoundError as e:
            if not spec.optional:
                raise
            skipped[spec.name] = str(e)
            continue
        own = spec.filter_config is not None
        method_fcfg[spec.name] = _filter_config(_method_filter_path(spec), dt) if own else fcfg
        fcfg_source[spec.name] = spec.filter_config if own else (filter_config_path or "defaults")
    n_traj = len(suite.objects) * suite.trajectories_per_object
    main_res = suite.tactile_resolutions[0]
    bar = tqdm(total=n_traj, desc="recording", disable=not progress)
    trajs = record_trajectories(suite, main_res, bar)   # the other resolutions: one at a time, in the sweep
    bar.close()
    results: dict[str, Any] = {"suite": suite.name, "env_options": dict(suite.env_options), "methods": {},
                               "skipped_methods": skipped,
                               "filter_config": fcfg.__dict__, "trajectories": len(trajs),
                               "frames": int(sum(len(t.frames) for t in trajs)),
                               "dropped": int(sum(t.dropped for t in trajs)),
                               "env_step_ms_median": float(np.median(np.concatenate([t.step_ms[1:] for t in trajs]))),
                               "provenance": {"frames": trajectory_digests(trajs), "runtime": runtime_info()}}
    per_method_errors: dict[str, dict[str, list[FrameErrors]]] = {}
    bar = tqdm(total=len(estimators) * len(trajs), desc="estimating", disable=not progress)
    for name, est in estimators.items():
        raw_all, flt_all = [], []
        for t in trajs:
            raw, flt = run_on_trajectory(est, t, method_fcfg[name])
            raw_all.append(frame_errors(raw, t.poses, model_pts[t.object_name], t.symmetry))
            flt_all.append(frame_errors(flt, t.poses, model_pts[t.object_name], t.symmetry))
            bar.update(1)
        per_method_errors[name] = {"raw": raw_all, "filtered": flt_all}
    bar.close()
    sym_objects = {t.object_name for t in trajs if t.symmetry.is_symmetric or t.symmetry.near_symmetric}
    occ = np.concatenate([t.occlusion for t in trajs])
    ntac = np.concatenate([t.n_tactile for t in trajs]).astype(float)
    obj_of_frame = np.concatenate([[t.object_name] * len(t.frames) for t in trajs])
    is_sym = np.isin(obj_of_frame, sorted(sym_objects))
    tac_edges = np.unique(np.quantile(ntac, np.linspace(0, 1, 6))) if len(ntac) else np.array([0.0])
    if len(tac_edges) < 2:   # every frame touched by as many taxels: one bin around that count
        tac_edges = np.array([tac_edges[0], tac_edges[0] + 1.0])
    occ_series, tac_series = {}, {}
    for name, errs in per_method_errors.items():
        entry: dict[str, Any] = {}
        for mode in ("raw", "filtered"):
            e, traj = FrameErrors.concat(errs[mode]), trajectory_labels(errs[mode])
            s = _summary(e, traj)
            s["symmetric_objects"] = _summary(e.select(is_sym), traj[is_sym])
            s["other_objects"] = _summary(e.select(~is_sym), traj[~is_sym])
            s["per_object"] = {o: _summary(e.select(obj_of_frame == o), traj[obj_of_frame == o])
                               for o in suite.objects}
            s["vs_occlusion"] = binned_stats(occ, e.angular_sym, list(suite.occlusion_bins), traj)
            s["vs_occlusion_position_cm"] = binned_stats(occ, e.position * 100, list(suite.occlusion_bins), traj)
            s["vs_tactile_contacts"] = binned_stats(ntac, e.angular_sym, list(tac_edges), traj)
            entry[mode] = s
            occ_series[f"{name} ({mode})"] = s["vs_occlusion"]
            tac_series[f"{name} ({mode})"] = s["vs_tactile_contacts"]
        raw_flip = entry["raw"]["symmetric_objects"]["flip_rate"]
        flt_flip = entry["filtered"]["symmetric_objects"]["flip_rate"]
        entry["flip_reduction_symmetric"] = (1.0 - flt_flip / raw_flip) if raw_flip and raw_flip > 0 else None
        entry["filter_effect"] = filter_effect(errs["raw"], errs["filtered"])
        entry["filter_config"] = {"source": fcfg_source[name], **method_fcfg[name].__dict__}
        results["methods"][name] = entry
    in_sweep = _sweep_indices(trajs, suite.sweep_trajectories)
    results["sweep_trajectories"] = len(in_sweep)
    results["sweeps"] = sweeps
    results["methods_selected"] = selected
    sweep_trajs = [trajs[i] for i in in_sweep]
    sweep_raw = {name: [errs["raw"][i] for i in in_sweep] for name, errs in per_method_errors.items()}
    bar = tqdm(total=_sweep_size(suite, estimators, sweep_trajs), desc="sweeps", disable=not progress)
    results["tactile_budget_sweep"] = _budget_sweep(suite, estimators, sweep_trajs, model_pts, bar)
    results["tactile_resolution_sweep"] = _resolution_sweep(suite, estimators, sweep_raw, model_pts, bar)
    bar.close()
    results["loop_rate"] = _loop_rate(suite, estimators, method_fcfg)
    results["seconds"] = round(time.perf_counter() - t_start, 1)
    _plots(out, occ_series, tac_series, results, per_method_errors, trajs, suite)
    write_json(out / "results.json", results)
    (out / "report.md").write_text(render_report(results, suite))
    return results


def _sweep_indices(trajs, per_object: int) -> list[int]:
    """Indices of each object's first ``per_object`` trajectories (the ones the sweeps rerun)."""
    seen: dict[str, int] = {}
    keep = []
    for i, t in enumerate(trajs):
        seen[t.object_name] = seen.get(t.object_name, 0) + 1
        if seen[t.object_name] <= per_object:
            keep.append(i)
    return keep


def _sweep_size(suite, methods, trajs) -> int:
    """Trajectory runs the two sweeps make (for the progress bar)."""
    n_budget = sum(not getattr(e, "uses_ground_truth", False) for e in methods.values())
    n_res = len(suite.tactile_resolutions) - 1
    return len(trajs) * (n_budget * len(suite.tactile_point_budgets) + (len(methods) + 1) * n_res)


def _budget_sweep(suite, methods, trajs, model_pts, bar) -> dict[str, Any]:
    """Raw errors with each tactile point budget (the paper's Fig. 6), per method (not the oracle)."""
    out = {}
    for name, est in methods.items():
        if getattr(est, "uses_ground_truth", False) or not suite.tactile_point_budgets:
            continue
        out[name] = {}
        for budget in suite.tactile_point_budgets:
            rng = np.random.default_rng(budget)
            errs = []
            for t in trajs:
                sub = dataclasses.replace(t, frames=[subsample_tactile(f, budget, rng) for f in t.frames])
                errs.append(frame_errors(raw_estimates(est, sub), t.poses, model_pts[t.object_name], t.symmetry))
                bar.update(1)
            out[name][str(budget)] = _summary_of(errs)
    return out


def _resolution_sweep(suite, methods, sweep_raw, model_pts, bar) -> dict[str, Any]:
    """Raw errors at each tactile resolution: the main one from the main run's errors on the sweep's
    trajectories (``sweep_raw``: method -> their FrameErrors); each other one on those trajectories
    re-recorded at it (one resolution in memory at a time: the full suite's frames at four resolutions
    would need some 15 GB)."""
    if len(suite.tactile_resolutions) < 2:
        return {}
    main_res = suite.tactile_resolutions[0]
    out: dict[str, Any] = {name: {str(main_res): _summary_of(sweep_raw[name])} for name in methods}
    for r in suite.tactile_resolutions[1:]:
        trajs = record_trajectories(suite, r, bar, per_object=suite.sweep_trajectories)
        for name, est in methods.items():
            errs = []
            for t in trajs:
                errs.append(frame_errors(raw_estimates(est, t), t.poses, model_pts[t.object_name], t.symmetry))
                bar.update(1)
            out[name][str(r)] = _summary_of(errs)
        del trajs
    return out


def _loop_rate(suite, methods, method_fcfg) -> dict[str, Any]:
    """Hz of the whole loop: env step with rendering + estimate + filter, through the wrapper."""
    import gymnasium as gym

    from vihope_env.wrappers import ViHOPEObservation

    out = {}
    for name, est in methods.items():
        if getattr(est, "uses_ground_truth", False):
            continue
        env = ViHOPEObservation(gym.make(suite.env_id, object_name=suite.objects[0], image_size=suite.image_size,
                                         tactile_resolution=suite.tactile_resolutions[0], **suite.env_options),
                                estimator=est, filter=method_fcfg[name])
        env.reset(seed=0)
        zero = np.zeros(env.action_space.shape, np.float32)
        times = []
        for _ in range(suite.loop_rate_steps):
            t0 = time.perf_counter()
            _, _, term, trunc, _ = env.step(zero)
            times.append(time.perf_counter() - t0)
            if term or trunc:
                env.reset(seed=1)
        env.close()
        out[name] = {"hz_median": float(1.0 / np.median(times)), "ms_median": float(1e3 * np.median(times))}
    return out


def _plots(out: Path, occ_series, tac_series, results, per_method_errors, trajs, suite) -> None:
    plot_binned(occ_series, "occlusion (fraction of silhouette hidden)", "angular sym. error (deg)",
                out / "error_vs_occlusion.png")
    plot_binned(tac_series, "taxels in contact", "angular sym. error (deg)", out / "error_vs_tactile_contacts.png")
    sweep = results["tactile_budget_sweep"]
    if sweep:
        series = {n: [{"lo": int(b), "hi": int(b), "n": s["frames"], "mean": s["angular_sym"]["mean"],
                       "ci": s["angular_sym"]["ci95"]} for b, s in d.items()] for n, d in sweep.items()}
        plot_binned(series, "tactile points given to the estimator", "angular sym. error (deg)",
                    out / "error_vs_tactile_budget.png")
    for i, t in enumerate(trajs[: suite.time_series_trajectories]):
        series = {}
        for name, errs in per_method_errors.items():
            series[f"{name} raw"] = errs["raw"][i].angular_sym
            series[f"{name} filtered"] = errs["filtered"][i].angular_sym
        plot_series(np.arange(len(t.frames)), series, "step", "angular sym. error (deg)",
                    out / f"error_over_time_{i}_{t.object_name}.png")


def add_track_command(sub) -> None:
    """Register ``track`` on the vihope-bench sub-parser."""
    p = sub.add_parser("track", help="tracking benchmark over a suite in tasks/tracking/")
    p.add_argument("--suite", default="quick", help="suite name (tasks/tracking/NAME.toml) or a .toml path")
    p.add_argument("--out", default=None, help="report folder (default runs/track_<suite>)")
    p.add_argument("--filter-config", default=None, help="JSON of PoseFilterConfig fields (tuned on val)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-sweeps", action="store_true",
                   help="the main table alone: the suite's first tactile resolution, no tactile-budget sweep")
    p.add_argument("--method", action="append", default=None, metavar="NAME",
                   help="run only this method of the suite (repeat for several; default: all), on the same frames")

    def _run(args: argparse.Namespace) -> int:
        out = args.out or f"runs/track_{Path(args.suite).stem}"
        filter_cfg = args.filter_config
        if filter_cfg is None:
            from vihope.resources import resource_path
            try:
                filter_cfg = str(resource_path("assets", "filter/pose_filter_tuned.json"))
            except FileNotFoundError:
                filter_cfg = None
        results = run_track(args.suite, out, filter_cfg, progress=not args.no_progress, sweeps=not args.no_sweeps,
                            methods=args.method)
        report = (Path(out) / "report.md").read_text()
        print(report)
        print(f"report: {Path(out) / 'report.md'}  plots + results.json in {out}/", file=sys.stderr)
        return 0 if results["methods"] else 1

    p.set_defaults(func=_run)

"""The Markdown report of a tracking-benchmark run (:func:`vihope_env.bench.track.run_track`'s results)."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import numpy as np

from vihope.report import format_difference, markdown_table
from vihope_env.bench.provenance import provenance_markdown

#: A flip: an angular-sym. error over this many degrees.
FLIP_DEG = 90.0
#: Fewest trajectories a reported 95% interval is computed from (fewer: "± n/a").
MIN_TRAJECTORIES_FOR_CI = 3


def render_report(results: dict[str, Any], suite) -> str:
    """The Markdown report of :func:`run_track` results."""
    lines = [f"# Tracking benchmark: suite `{suite.name}`", "", suite.description, "",
             f"Command: `vihope-bench track --suite {suite.name}"
             f"{'' if results.get('sweeps', True) else ' --no-sweeps'}"
             + "".join(f' --method "{m}"' for m in results.get("methods_selected") or ()) + "`  ",
             f"{results['trajectories']} held-out trajectories ({suite.seed_split} seeds), {results['frames']} frames, "
             f"{results['dropped']} dropped; objects: {', '.join(suite.objects)}; tactile {suite.tactile_resolutions[0]}x"
             f"{suite.tactile_resolutions[0]}; "
             + (f"env options: {', '.join(f'{k}={v}' for k, v in suite.env_options.items())}; "
                if suite.env_options else "")
             + f"machine: {platform.machine()}, {results['seconds']} s.", ""]
    if results["skipped_methods"]:
        lines += [f"Skipped (not available): {', '.join(results['skipped_methods'])}", ""]
    header = ["Method", "Filter", "Position (cm)", "Angular (deg)", "Angular sym. (deg)", "ADD (cm)", "ADD-S (cm)",
              f"Flip rate (>{FLIP_DEG:.0f} deg)", "Valid", "Latency (ms, median)"]
    rows = []
    for name, entry in results["methods"].items():
        for mode in ("raw", "filtered"):
            s = entry[mode]
            rows.append([name, mode] + [_mc(s[k]) for k in ("position", "angular", "angular_sym", "add", "add_s")]
                        + [f"{100 * s['flip_rate']:.1f}%", f"{100 * s['valid_rate']:.0f}%",
                           f"{s['latency_ms_median']:.2f}"])
    lines += ["## Methods", "", "Angular: the paper's plain error. Angular sym.: what is left after the object's "
              "declared symmetry (cans, boxes; not the near-symmetric mustard bottle, wrench, scissors, whose "
              f"appearance tells the poses apart). Flip: angular sym. error over {FLIP_DEG:.0f} deg. ± here and "
              "below: the 95% interval over trajectories (frames of one trajectory are not independent; "
              "`vihope.metrics.clustered_mean_ci95`; n/a from fewer than "
              f"{MIN_TRAJECTORIES_FOR_CI}); the plots' bars too.", "",
              markdown_table(header, rows), ""]
    sources = {name: entry["filter_config"]["source"] for name, entry in results["methods"].items()}
    if len(set(sources.values())) > 1:
        lines += ["Filter parameters per method: " + "; ".join(f"{n}: `{_filter_label(src)}`"
                                                                for n, src in sources.items()) + ".", ""]
    rows = []
    for name, entry in results["methods"].items():
        r, f = entry["raw"], entry["filtered"]
        red = entry["flip_reduction_symmetric"]
        rows.append([name, f"{100 * r['symmetric_objects']['flip_rate']:.1f}%",
                     f"{100 * f['symmetric_objects']['flip_rate']:.1f}%", "n/a" if red is None else f"{100 * red:.0f}%",
                     _mc(r["other_objects"]["angular_sym"]), _mc(f["other_objects"]["angular_sym"])])
    lines += ["## Flip suppression", "", "Symmetric and near-symmetric objects: flip rate raw vs filtered; "
              "other objects: angular sym. error raw vs filtered (deg).", "",
              markdown_table(["Method", "Flips raw", "Flips filtered", "Reduction", "Angular others raw",
                              "Angular others filtered"], rows), ""]
    rows = [[name, str(e["filter_effect"]["trajectories"])]
            + [format_difference(e["filter_effect"][k]["mean"], e["filter_effect"][k]["ci95"])
               for k in ("position", "angular_sym", "add_s")]
            for name, e in results["methods"].items()]
    lines += ["## Filter effect (paired by trajectory)", "", "Filtered minus raw error on the same frames "
              "(negative: the filter helps); ± is the 95% interval over trajectories, each trajectory's mean "
              "difference counting once (its frames are not independent).", "",
              markdown_table(["Method", "Trajectories", "Δ Position (cm)", "Δ Angular sym. (deg)", "Δ ADD-S (cm)"],
                             rows), ""]
    rows = []
    for name, entry in results["methods"].items():
        for obj, s in entry["filtered"]["per_object"].items():
            rows.append([name, obj, _mc(s["position"]), _mc(s["angular_sym"]), _mc(s["add_s"]),
                         f"{100 * s['flip_rate']:.1f}%"])
    lines += ["## Per object (filtered)", "", markdown_table(["Method", "Object", "Position (cm)", "Angular sym. (deg)",
                                                              "ADD-S (cm)", "Flip rate"], rows), ""]
    rows = [[n, f"{v['hz_median']:.1f}", f"{v['ms_median']:.1f}"] for n, v in results["loop_rate"].items()]
    lines += ["## Closed loop rate", "", "env.step with rendering + estimate + filter through `ViHOPEObservation`; "
              f"env.step alone: {results['env_step_ms_median']:.2f} ms (median).", "",
              markdown_table(["Method", "Hz (median)", "ms/step"], rows), ""]
    swept = results["tactile_budget_sweep"] or results["tactile_resolution_sweep"]
    if swept and results["sweep_trajectories"] < results["trajectories"]:
        lines += [f"The two sweeps below use each object's first {suite.sweep_trajectories} of its "
                  f"{suite.trajectories_per_object} trajectories ({results['sweep_trajectories']} of "
                  f"{results['trajectories']}; `sweep_trajectories_per_object`).", ""]
    if results["tactile_budget_sweep"]:
        rows = [[n, b, _mc(s["position"]), _mc(s["angular_sym"])] for n, d in results["tactile_budget_sweep"].items()
                for b, s in d.items()]
        lines += ["## Tactile point budget (raw)", "", markdown_table(["Method", "Tactile points", "Position (cm)",
                                                                       "Angular sym. (deg)"], rows), ""]
    if results["tactile_resolution_sweep"]:
        rows = [[n, r, _mc(s["position"]), _mc(s["angular_sym"])] for n, d in results["tactile_resolution_sweep"].items()
                for r, s in d.items()]
        lines += ["## Tactile resolution (raw)", "", markdown_table(["Method", "Taxels per side", "Position (cm)",
                                                                     "Angular sym. (deg)"], rows), ""]
    if "provenance" in results:
        lines += provenance_markdown(results["provenance"])
    lines += ["Plots: `error_vs_occlusion.png`, `error_vs_tactile_contacts.png`, `error_vs_tactile_budget.png`, "
              "`error_over_time_*.png`. Every number: `results.json`.", ""]
    return "\n".join(lines)


def _filter_label(source: str) -> str:
    """A filter config's source as the report shows it: ``assets/...`` for shipped files."""
    if source == "defaults":
        return "PoseFilterConfig defaults"
    parts = Path(source).parts
    if not Path(source).is_absolute():
        return f"assets/{source}"
    if "assets" in parts:
        return "/".join(parts[len(parts) - 1 - parts[::-1].index("assets"):])
    return source


def _mc(d: dict[str, float]) -> str:
    m, ci = d["mean"], d["ci95"]
    if not np.isfinite(m):
        return "n/a"
    return f"{m:.3f} ± {ci:.3f}" if np.isfinite(ci) else f"{m:.3f} ± n/a"

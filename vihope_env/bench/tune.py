"""``vihope-bench tune-filter``: choose PoseFilter noise/gating parameters on VALIDATION trajectories.

Never on test: the suite's seeds are replaced by the validation split's. The result is a JSON of
PoseFilterConfig fields. ``vihope-bench track`` loads ``assets/filter/pose_filter_tuned.json`` for
every method, except where a suite's method names its own ``filter_config`` (a file this command
wrote with ``--method`` that method and ``--out`` that path).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

__all__ = ["tune_on_validation", "add_tune_command", "DEFAULT_GRID"]

DEFAULT_GRID = {
    "rotation_measurement_noise": [0.04, 0.08, 0.16],
    "position_measurement_noise": [0.003, 0.006],
    "gate_deg": [35.0, 50.0, 70.0],
    "confirm_frames": [3, 5],
    "face_window": [0, 50, 100],
}


def tune_on_validation(suite_name: str, method_name: str | None = None, grid: dict | None = None,
                       progress: bool = True, workers: int = 1) -> tuple[dict, dict]:
    """Record the suite's objects on validation seeds, estimate with one method, grid-search the filter
    (the candidates scored in ``workers`` processes: :func:`vihope.filter_tuning.score_candidates`).

    Returns (PoseFilterConfig fields, info about the search).
    """
    from tqdm import tqdm

    from vihope.filter import PoseFilterConfig
    from vihope.filter_tuning import best_candidate, score_candidates, score_filter
    from vihope_env.bench.rollout import record_trajectories
    from vihope_env.bench.scoring import make_method, run_on_trajectory
    from vihope_env.bench.suite import load_suite
    from vihope_env.sim import SimConfig

    suite = dataclasses.replace(load_suite(suite_name), seed_split="val")
    # the default is the first estimator proper; an oracle (truth + controlled noise and flips) when named
    specs = [m for m in suite.methods if (m.name == method_name if method_name is not None else m.kind != "oracle")]
    if not specs:
        raise ValueError(f"suite {suite.name} has no method {method_name!r} to tune on; "
                         f"choose from {[m.name for m in suite.methods]}")
    estimator = make_method(specs[0], suite.objects)
    bar = tqdm(total=len(suite.objects) * suite.trajectories_per_object, desc="recording (val)", disable=not progress)
    trajs = record_trajectories(suite, suite.tactile_resolutions[0], bar)
    bar.close()
    data = [(t.poses, run_on_trajectory(estimator, t, None)[0], t.symmetry) for t in trajs]
    base = PoseFilterConfig(dt=SimConfig().timestep * SimConfig().n_substeps)
    grid = grid or DEFAULT_GRID
    scored = score_candidates(data, grid, base=base, workers=workers)
    best, best_score = best_candidate(scored)
    # the default's score: the grid's, when the grid holds the default (scoring is deterministic)
    score_default = next((score for config, score in scored if config == base), None)
    info = {"suite": suite.name, "method": specs[0].name, "split": "val", "trajectories": len(trajs),
            "grid": grid, "score_raw": score_filter(None, data),
            "score_default": score_filter(base, data) if score_default is None else score_default,
            "score_tuned": best_score,
            "candidates": [{**{k: getattr(c, k) for k in grid}, "score": score} for c, score in scored]}
    fields = {k: v for k, v in dataclasses.asdict(best).items() if k != "dt"}
    return fields, info


def add_tune_command(sub) -> None:
    """Register ``tune-filter`` on the vihope-bench sub-parser."""
    p = sub.add_parser("tune-filter", help="tune the PoseFilter on validation trajectories")
    p.add_argument("--suite", default="quick")
    p.add_argument("--method", default=None,
                   help="method of the suite to tune on, an oracle included (default: the first non-oracle)")
    p.add_argument("--out", default="assets/filter/pose_filter_tuned.json")
    p.add_argument("--grid", default=None,
                   help='JSON object of PoseFilterConfig field -> list of values to search, e.g. '
                        '\'{"gate_deg": [35, 90], "confirm_frames": [3, 5]}\' (default: DEFAULT_GRID)')
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes scoring the grid's candidates (default: one a core; the same scores with any)")

    def _run(args: argparse.Namespace) -> int:
        from vihope.report import write_json   # (matplotlib: not at CLI start-up)

        grid = None
        if args.grid is not None:
            try:
                grid = json.loads(args.grid)
            except json.JSONDecodeError as e:
                raise ValueError(f"--grid must be a JSON object, got {args.grid!r} ({e})") from e
            if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
                raise ValueError(f"--grid must map PoseFilterConfig fields to non-empty lists, got {args.grid!r}")
        if args.workers < 1:
            raise ValueError(f"tune-filter: --workers must be >= 1, got {args.workers}")
        fields, info = tune_on_validation(args.suite, args.method, grid, workers=args.workers)
        out = write_json(args.out, {**fields, "_tuned_on": info})   # atomic: never a half-written file
        print(json.dumps({"written": str(out), **info}, indent=1))
        return 0

    p.set_defaults(func=_run)

"""The tracking benchmark end to end on a tiny suite, and suite validation."""

import json

import pytest

from vihope_env.bench.suite import load_suite

TINY = """
name = "tiny"
description = "test"
objects = ["scissors"]
trajectories_per_object = 1
steps = 80
image_size = [64, 64]
tactile_resolutions = [4]
tactile_point_budgets = [0, 10]
occlusion_bins = [0.0, 0.5, 1.0]
time_series_trajectories = 1
loop_rate_steps = 3

[[methods]]
name = "oracle"
kind = "oracle"
rotation_noise_deg = 1.0
flip_rate = 0.2

[[methods]]
name = "missing"
kind = "checkpoint"
path = "checkpoints/does_not_exist.pt"
optional = true
"""


def test_tiny_suite_writes_report(tmp_path):
    from vihope_env.bench.track import run_track

    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    out = tmp_path / "report"
    res = run_track(str(suite), out, progress=False)
    assert (out / "report.md").exists() and (out / "error_vs_occlusion.png").exists()
    data = json.loads((out / "results.json").read_text())
    assert data["frames"] == res["frames"] > 10
    m = data["methods"]["oracle"]
    assert m["raw"]["flip_rate"] > 0.1
    # A flipped first frame takes the filter a few frames to undo (tests/test_wrapper.py checks that
    # later flips are all suppressed); over an 81-frame trajectory the rate must still fall by half.
    assert m["filtered"]["flip_rate"] <= 0.5 * m["raw"]["flip_rate"]
    assert "missing" in data["skipped_methods"]
    assert "| oracle | filtered |" in (out / "report.md").read_text()
    effect = m["filter_effect"]
    assert effect["trajectories"] == 1 and effect["angular_sym"]["mean"] < 0   # the filter removes flips
    assert "## Filter effect (paired by trajectory)" in (out / "report.md").read_text()
    prov = data["provenance"]
    assert set(prov["frames"]) == {"truth", "rgb", "depth", "mask", "tactile"}
    assert prov["runtime"]["packages"]["mujoco"] and "## Provenance" in (out / "report.md").read_text()


def test_shipped_suites_load():
    for name in ("quick", "standard", "full"):
        s = load_suite(name)
        assert s.seed_split in ("val", "test") and s.methods


def test_bench_cli_names_a_missing_suite_without_a_traceback(capsys):
    from vihope_env.cli.bench import main

    assert main(["track", "--suite", "nosuchsuite", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vihope-bench: error: tasks/tracking/nosuchsuite.toml not found; tried:")
    for grid, message in (("{not json", "--grid must be a JSON object"),
                          ('{"gate_deg": []}', "--grid must map PoseFilterConfig fields to non-empty lists")):
        assert main(["tune-filter", "--suite", "quick", "--grid", grid, "--out", "/nonexistent/x.json"]) == 2
        assert message in capsys.readouterr().err


def test_suite_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nunknown_key = 1\n')
    with pytest.raises(ValueError, match="unknown keys"):
        load_suite(str(bad))
    with pytest.raises(FileNotFoundError, match="nosuchsuite"):
        load_suite("nosuchsuite")
    bad.write_text('name = "bad"\nseed_split = "train"\n[[methods]]\nname="o"\nkind="oracle"\n')
    with pytest.raises(ValueError, match="seed_split"):
        load_suite(str(bad))
    bad.write_text('name = "bad"\n[env_options]\ngravity = 0\n[[methods]]\nname="o"\nkind="oracle"\n')
    with pytest.raises(ValueError, match=r"unknown env_options \['gravity'\]; allowed"):
        load_suite(str(bad))
    assert load_suite("quick_sensor_noise").env_options["depth_noise"] == 0.002


SWEEP = """
name = "sweep"
description = "test"
objects = ["banana"]
trajectories_per_object = 1
steps = 12
image_size = [64, 64]
tactile_resolutions = [4, 8]
tactile_point_budgets = [0, 20]
occlusion_bins = [0.0, 0.5, 1.0]
time_series_trajectories = 1
loop_rate_steps = 2

[[methods]]
name = "ViHOPE"
kind = "checkpoint"
path = "checkpoints/vihope_default.pt"
num_threads = 1
decode_voxels = false

[[methods]]
name = "ICP"
kind = "icp"
"""


def test_sweeps_batch_learned_methods_and_reuse_the_main_run(tmp_path):
    """Both sweeps cover every method and budget/resolution; the main resolution's sweep entry is the
    main run's raw result; a learned method's batched sweep estimates match its frame-by-frame ones."""
    import numpy as np

    from vihope_env.bench.rollout import record_trajectories
    from vihope_env.bench.scoring import make_method, raw_estimates, run_on_trajectory
    from vihope_env.bench.track import run_track

    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    res = run_track(str(path), tmp_path / "report", progress=False)
    assert set(res["tactile_budget_sweep"]) == {"ViHOPE", "ICP"}
    assert all(set(d) == {"0", "20"} for d in res["tactile_budget_sweep"].values())
    for name, by_res in res["tactile_resolution_sweep"].items():
        assert set(by_res) == {"4", "8"}
        assert by_res["4"]["angular_sym"] == pytest.approx(res["methods"][name]["raw"]["angular_sym"], nan_ok=True)
    suite = load_suite(str(path))
    traj = record_trajectories(suite, 4)[0]
    est = make_method(suite.methods[0], suite.objects)
    batched = np.stack([e.pose for e in raw_estimates(est, traj)])
    single = np.stack([e.pose for e in run_on_trajectory(est, traj, None)[0]])
    np.testing.assert_allclose(batched, single, atol=1e-5)


def test_sweeps_on_a_subset_of_trajectories(tmp_path):
    """``sweep_trajectories_per_object`` runs both sweeps on each object's first trajectories only:
    every sweep entry, the main resolution's included, counts their frames alone, and the report
    says so; out-of-range values are refused."""
    from vihope_env.bench.track import run_track

    text = SWEEP.replace("trajectories_per_object = 1", "trajectories_per_object = 2\nsweep_trajectories_per_object = 1")
    text = text[:text.index("[[methods]]")] + '[[methods]]\nname = "ICP"\nkind = "icp"\n'
    path = tmp_path / "subset.toml"
    path.write_text(text)
    res = run_track(str(path), tmp_path / "report", progress=False)
    assert res["trajectories"] == 2 and res["sweep_trajectories"] == 1
    one_traj = res["frames"] // 2    # both trajectories run the suite's 12 steps (+ reset): none dropped
    assert res["dropped"] == 0 and res["frames"] == 2 * one_traj
    for budget in ("0", "20"):
        assert res["tactile_budget_sweep"]["ICP"][budget]["frames"] == one_traj
    by_res = res["tactile_resolution_sweep"]["ICP"]
    assert by_res["4"]["frames"] == by_res["8"]["frames"] == one_traj
    assert res["methods"]["ICP"]["raw"]["frames"] == 2 * one_traj
    assert "first 1 of its 2 trajectories" in (tmp_path / "report" / "report.md").read_text()
    for bad in ("3", "0", '"two"'):
        path.write_text(text.replace("sweep_trajectories_per_object = 1", f"sweep_trajectories_per_object = {bad}"))
        with pytest.raises(ValueError, match="sweep_trajectories_per_object must be in"):
            load_suite(str(path))


def test_no_sweeps_runs_the_main_table_alone(tmp_path, capsys):
    """``--no-sweeps`` (``sweeps=False``) keeps the main table as the full run has it, at the suite's
    first tactile resolution, and runs neither sweep; the report has no sweep section."""
    from vihope_env.bench.track import run_track
    from vihope_env.cli.bench import main

    text = SWEEP[:SWEEP.index("[[methods]]")] + '[[methods]]\nname = "ICP"\nkind = "icp"\n'
    path = tmp_path / "icp.toml"
    path.write_text(text)
    full = run_track(str(path), tmp_path / "full", progress=False)
    assert full["tactile_budget_sweep"] and full["tactile_resolution_sweep"]
    assert main(["track", "--suite", str(path), "--out", str(tmp_path / "main"), "--no-progress", "--no-sweeps"]) == 0
    alone = json.loads((tmp_path / "main" / "results.json").read_text())
    assert alone["tactile_budget_sweep"] == {} and alone["tactile_resolution_sweep"] == {}
    assert alone["frames"] == full["frames"]
    full = json.loads((tmp_path / "full" / "results.json").read_text())
    for filt in ("raw", "filtered"):
        assert alone["methods"]["ICP"][filt]["angular_sym"] == full["methods"]["ICP"][filt]["angular_sym"]
    report = (tmp_path / "main" / "report.md").read_text()
    assert "--no-sweeps`" in report
    assert "## Tactile point budget" not in report and "## Tactile point budget" in (tmp_path / "full" / "report.md").read_text()
    assert "| ICP | raw |" in capsys.readouterr().out


def test_method_selection_runs_those_methods_alone_on_the_same_frames(tmp_path):
    """``--method NAME`` (``methods=[...]``) runs only the named methods of a suite, on the frames the
    whole suite sees, with the rows the whole run gives them; an unknown name is refused with the choices."""
    from vihope_env.bench.track import run_track
    from vihope_env.cli.bench import main

    oracle = '[[methods]]\nname = "oracle, noisy"\nkind = "oracle"\nrotation_noise_deg = 1.0\n'
    text = SWEEP[:SWEEP.index("[[methods]]")] + '[[methods]]\nname = "ICP"\nkind = "icp"\n' + oracle
    path = tmp_path / "two.toml"
    path.write_text(text)
    both = run_track(str(path), tmp_path / "both", progress=False, sweeps=False)
    assert set(both["methods"]) == {"ICP", "oracle, noisy"}
    assert main(["track", "--suite", str(path), "--out", str(tmp_path / "one"), "--no-progress", "--no-sweeps",
                 "--method", "oracle, noisy"]) == 0
    one = json.loads((tmp_path / "one" / "results.json").read_text())
    assert list(one["methods"]) == ["oracle, noisy"] and one["frames"] == both["frames"]
    assert one["provenance"]["frames"] == both["provenance"]["frames"]
    both = json.loads((tmp_path / "both" / "results.json").read_text())
    for filt in ("raw", "filtered"):
        assert one["methods"]["oracle, noisy"][filt]["angular_sym"] == both["methods"]["oracle, noisy"][filt]["angular_sym"]
    assert '--no-sweeps --method "oracle, noisy"`' in (tmp_path / "one" / "report.md").read_text()
    with pytest.raises(ValueError, match=r"--method \['ICP2'\]: suite .* has no such method; choose from \['ICP'"):
        run_track(str(path), tmp_path / "bad", progress=False, methods=["ICP2"])


def test_a_method_can_bring_its_own_filter_config(tmp_path):
    """A method's ``filter_config`` drives its filtered run alone: two identical oracles, one with a
    filter that never gates (so it follows every flip), give the same raw errors and different
    filtered ones; results and report name each method's filter; a bad value is refused."""
    from vihope_env.bench.track import run_track

    own = tmp_path / "no_gate.json"
    own.write_text(json.dumps({"gate_deg": 180.0, "_note": "follows every flip"}))
    oracle = '[[methods]]\nname = "{n}"\nkind = "oracle"\nrotation_noise_deg = 1.0\nflip_rate = 0.2\n'
    text = TINY[:TINY.index("[[methods]]")] + oracle.format(n="shared") + oracle.format(n="own") \
        + f'filter_config = "{own}"\n'
    path = tmp_path / "own.toml"
    path.write_text(text)
    res = run_track(str(path), tmp_path / "report", progress=False)
    shared, mine = res["methods"]["shared"], res["methods"]["own"]
    assert shared["raw"]["angular_sym"] == pytest.approx(mine["raw"]["angular_sym"], nan_ok=True)
    assert mine["filter_config"]["source"] == str(own) and mine["filter_config"]["gate_deg"] == 180.0
    assert shared["filter_config"]["source"] == "defaults" and shared["filter_config"]["gate_deg"] < 180.0
    assert mine["filtered"]["flip_rate"] > shared["filtered"]["flip_rate"]
    assert f"shared: `PoseFilterConfig defaults`; own: `{own}`" in (tmp_path / "report" / "report.md").read_text()
    path.write_text(text.replace(f'filter_config = "{own}"', "filter_config = 3"))
    with pytest.raises(ValueError, match="filter_config must be a path string"):
        load_suite(str(path))
    own.write_text(json.dumps({"gate": 10.0}))
    path.write_text(text)
    with pytest.raises(ValueError, match="not a PoseFilterConfig JSON"):
        run_track(str(path), tmp_path / "report2", progress=False)


def test_tune_filter_on_a_named_oracle_prefers_face_consensus(tmp_path):
    from vihope_env.bench.tune import tune_on_validation

    path = tmp_path / "tiny.toml"
    path.write_text(TINY.replace("steps = 80", "steps = 40"))
    fields, info = tune_on_validation(str(path), "oracle", {"face_window": [0, 40], "confirm_frames": [3]},
                                      progress=False)
    assert info["method"] == "oracle" and info["split"] == "val" and info["trajectories"] == 1
    # 20% independent flips of the scissors: the consensus keeps the right face through runs of them
    assert fields["face_window"] == 40
    assert info["score_tuned"] < info["score_default"] < info["score_raw"]
    # every grid point with its score, so the winner's margin can be read
    assert [c["face_window"] for c in info["candidates"]] == [0, 40]
    assert [c["confirm_frames"] for c in info["candidates"]] == [3, 3]
    assert info["candidates"][1]["score"] == info["score_tuned"] < info["candidates"][0]["score"]
    # a grid holding the default (confirm_frames 4, face_window 0) reports that candidate's score as the default's
    # (scored in two worker processes: the same scores as in one)
    _, with_default = tune_on_validation(str(path), "oracle", {"face_window": [0, 40]}, progress=False, workers=2)
    assert with_default["score_default"] == with_default["candidates"][0]["score"] == info["score_default"]
    with pytest.raises(ValueError, match="no method 'nosuch' to tune on"):
        tune_on_validation(str(path), "nosuch", progress=False)
    only_oracle = TINY[:TINY.index('[[methods]]\nname = "missing"')]
    path.write_text(only_oracle)
    with pytest.raises(ValueError, match="no method None to tune on"):   # no default: oracles must be named
        tune_on_validation(str(path), None, progress=False)


def test_shipped_suites_name_filter_files_that_load():
    from vihope.filter import load_filter_config
    from vihope.resources import resource_path

    for name in ("quick", "standard", "full", "quick_sensor_noise", "refine_ablation"):
        for m in load_suite(name).methods:
            if m.filter_config is not None:
                load_filter_config(resource_path("assets", m.filter_config))


def test_filter_effect_pairs_frames_and_counts_trajectories_once():
    import numpy as np

    from vihope_env.bench.scoring import FrameErrors, filter_effect

    def errs(ang, valid):
        n = len(ang)
        z = np.full(n, 0.01)
        return FrameErrors(z, np.asarray(ang, float), np.asarray(ang, float), z, z, np.asarray(valid, bool), z)

    raw = [errs([10, 170, 10], [1, 1, 1]), errs([20, 20], [1, 1])]
    flt = [errs([9, 9, np.nan], [1, 1, 0]), errs([18, 18], [1, 1])]
    e = filter_effect(raw, flt)
    # trajectory 1: -1 and -161 (the invalid third frame is left out) -> -81; trajectory 2: -2
    assert e["trajectories"] == 2 and e["angular_sym"]["mean"] == pytest.approx((-81 - 2) / 2)
    assert e["position"]["mean"] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="same frames"):
        filter_effect(raw, flt[:1])


def test_tracking_summary_intervals_are_over_trajectories():
    import numpy as np

    from vihope.metrics import mean_ci95
    from vihope_env.bench.scoring import FrameErrors
    from vihope_env.bench.track import _summary_of

    def errs(ang, n=20):
        v = np.full(n, float(ang))
        return FrameErrors(v / 1000, v, v, v / 1000, v / 1000, np.ones(n, bool), np.ones(n))

    s = _summary_of([errs(10), errs(20), errs(60)])      # 3 trajectories, 20 identical frames each
    assert s["trajectories"] == 3 and s["frames"] == 60
    assert (s["angular_sym"]["mean"], s["angular_sym"]["ci95"]) == pytest.approx(mean_ci95([10.0, 20.0, 60.0]))
    assert s["position"]["ci95"] == pytest.approx(mean_ci95([1.0, 2.0, 6.0])[1])          # cm
    assert s["angular_sym"]["ci95"] > 3 * mean_ci95(np.repeat([10.0, 20.0, 60.0], 20))[1]


def test_tracking_summary_reports_no_interval_from_two_trajectories():
    import numpy as np

    from vihope_env.bench.scoring import FrameErrors
    from vihope_env.bench.track import _summary_of
    from vihope_env.bench.track_report import _mc

    def errs(ang, n=5):
        v = np.full(n, float(ang))
        return FrameErrors(v / 1000, v, v, v / 1000, v / 1000, np.ones(n, bool), np.ones(n))

    s = _summary_of([errs(10), errs(170)])
    assert s["trajectories"] == 2 and s["angular_sym"]["mean"] == pytest.approx(90.0)
    assert np.isnan(s["angular_sym"]["ci95"]) and _mc(s["angular_sym"]) == "90.000 ± n/a"

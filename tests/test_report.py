"""Report helpers: strings, tables, binned statistics, PNG plots and atomic JSON, all in tmp_path."""

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest

from vihope.metrics import mean_ci95

from vihope.report import (
    binned_stats,
    format_mean_ci,
    markdown_table,
    plot_binned,
    plot_series,
    to_jsonable,
    write_json,
)


def test_format_mean_ci():
    x = np.arange(100, dtype=float)  # mean 49.5, half-width 1.96 * 29.011 / 10 = 5.686
    assert format_mean_ci(x) == "49.500 ± 5.686"
    assert format_mean_ci(x / 100.0, scale=100.0, digits=1) == "49.5 ± 5.7"
    assert format_mean_ci([]) == "n/a"
    assert format_mean_ci([0.194]) == "0.194 ± n/a"
    with pytest.raises(ValueError, match="digits must be an integer >= 0"):
        format_mean_ci([1.0], digits=-1)


def test_markdown_table():
    text = markdown_table(["method", "ADD-S (cm)"], [["ViHOPE", "0.194 ± 0.009"], ["ICP|pt2pl", "1.2"]])
    assert text == ("| method | ADD-S (cm) |\n"
                    "| --- | --- |\n"
                    "| ViHOPE | 0.194 ± 0.009 |\n"
                    "| ICP\\|pt2pl | 1.2 |\n")
    with pytest.raises(ValueError, match="row 0 has 1 cells, expected 2"):
        markdown_table(["a", "b"], [["x"]])


def test_binned_stats_counts_means_and_edges():
    x = np.array([0.0, 0.5, 1.0, 1.2, 1.5, 5.0])
    y = np.array([1.0, 3.0, 10.0, 20.0, 30.0, 99.0])
    bins = binned_stats(x, y, [0.0, 1.0, 2.0, 3.0])
    assert [b["n"] for b in bins] == [2, 3, 0]          # 1.0 opens [1, 2); 5.0 is outside
    assert [(b["lo"], b["hi"]) for b in bins] == [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0)]
    assert bins[0]["mean"] == pytest.approx(2.0)
    assert bins[1]["mean"] == pytest.approx(20.0)
    assert bins[1]["ci"] == pytest.approx(4.302652729911275 * 10.0 / math.sqrt(3.0))
    assert math.isnan(bins[2]["mean"])
    last = binned_stats([3.0], [7.0], [0.0, 1.0, 3.0])   # the last bin is closed on the right
    assert last[1]["n"] == 1
    with pytest.raises(ValueError, match="strictly increasing"):
        binned_stats(x, y, [1.0, 0.0])
    with pytest.raises(ValueError, match="same number of values"):
        binned_stats(x, y[:2], [0.0, 1.0])


def test_binned_stats_counts_each_trajectory_once_with_groups():
    # two trajectories of 20 near-identical frames each, in one bin: 2 samples, not 40
    x = np.full(40, 0.5)
    y = np.concatenate([np.full(20, 10.0), np.full(20, 30.0)]) + np.tile([0.0, 0.01], 20)
    traj = np.repeat([7, 8], 20)
    frames, trajectories = binned_stats(x, y, [0.0, 1.0])[0], binned_stats(x, y, [0.0, 1.0], traj)[0]
    assert trajectories["mean"] == pytest.approx(frames["mean"]) and trajectories["groups"] == 2
    assert trajectories["ci"] > 20 * frames["ci"]
    assert trajectories["ci"] == pytest.approx(mean_ci95([10.005, 30.005])[1], rel=1e-6)
    with pytest.raises(ValueError, match="one label per value"):
        binned_stats(x, y, [0.0, 1.0], traj[:3])


def _read_png(path):
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    return iio.imread(path)


def test_plot_binned_and_series_write_png(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, 200)
    bins_a = binned_stats(x, 2 * x + rng.normal(0, 0.1, 200), np.linspace(0, 1, 6))
    bins_b = binned_stats(x, x, np.linspace(0, 1, 6))
    out = plot_binned({"raw": bins_a, "filtered": bins_b}, "occlusion", "ADD-S (cm)", tmp_path / "sub" / "b.png")
    img = _read_png(out)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img[..., :3].std() > 1.0                      # something was drawn
    t = np.arange(50) * 0.04
    out2 = plot_series(t, {"error": np.sin(t), "filtered": np.cos(t)}, "t (s)", "deg", tmp_path / "s.png")
    assert _read_png(out2).shape[1] > 100
    with pytest.raises(ValueError, match="series 'bad' has 3 values, expected 50"):
        plot_series(t, {"bad": np.zeros(3)}, "t", "y", tmp_path / "x.png")


def test_write_json_converts_numpy_and_is_atomic(tmp_path):
    path = tmp_path / "out" / "results.json"
    obj = {"n": np.int64(3), "x": np.float32(0.5), "arr": np.arange(3), "ok": np.bool_(True),
           "nan": float("nan"), "inf": np.inf, "tuple": (1, 2), 4: "int key", "path": tmp_path}
    write_json(path, obj)
    data = json.loads(path.read_text())
    assert data == {"n": 3, "x": 0.5, "arr": [0, 1, 2], "ok": True, "nan": None, "inf": None,
                    "tuple": [1, 2], "4": "int key", "path": str(tmp_path)}
    write_json(path, {"v": 2})                           # replaces the file
    assert json.loads(path.read_text()) == {"v": 2}
    assert [p.name for p in path.parent.iterdir()] == ["results.json"]   # no temp file left
    with pytest.raises(ValueError, match="cannot write a object to JSON"):
        write_json(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"v": 2}      # a failed write leaves the old file intact
    assert [p.name for p in path.parent.iterdir()] == ["results.json"]


def test_to_jsonable_dataclass():
    from vihope.filter import PoseFilterConfig
    d = to_jsonable(PoseFilterConfig())
    assert d["gate_deg"] == PoseFilterConfig().gate_deg and isinstance(d["confirm_frames"], int)

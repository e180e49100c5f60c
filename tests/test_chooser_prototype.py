"""scripts/chooser_prototype.py and chooser_cnn_prototype.py, whose comparisons chose the mode chooser's design
(docs/results_history.md), run end to end."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "chooser_prototype.py"


def _run(*args: str, script: Path = SCRIPT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)


def test_extract_fit_and_faces_on_tiny_grid_heads(synthetic_root, tiny_grid_checkpoint, tmp_path):
    out = tmp_path / "val.npz"
    done = _run("extract", "--checkpoint", str(tiny_grid_checkpoint), "--data", str(synthetic_root), "--split", "val",
                "--out", str(out), "--points", "64")
    assert done.returncode == 0, done.stderr[-2000:]
    d = np.load(out)
    assert d["modes"].shape == (len(d["oid"]), 3, 4) and d["crop"].shape == (len(d["oid"]), 11)
    assert (d["npts"] <= 64).all() and (d["err"].min(1) <= d["err"][:, 0]).all()
    fit = _run("fit", "--train", str(out), "--eval", str(out), "--cells", "2", "--epochs", "1", "--extra", "inter,fi,crop")
    assert fit.returncode == 0, fit.stderr[-2000:]
    first, chosen, best = (float(v) for v in re.search(r"first ([\d.]+) chosen ([\d.]+) .*best of 3 ([\d.]+)",
                                                        fit.stdout).groups())
    assert best <= chosen + 1e-6 and best <= first + 1e-6      # no choice beats the best candidate
    faces = _run("faces", "--train", str(out), "--eval", str(out), "--objects", "flat_box", "--front-axis", "0,0,1")
    assert faces.returncode == 0, faces.stderr[-2000:]
    assert re.search(r"flat_box: face told on [\d.]+% of \d+ held-out frames", faces.stdout), faces.stdout
    # the crop-CNN variants (session 35) on the same extract
    cnn = SCRIPT.with_name("chooser_cnn_prototype.py")
    fit = _run("fit", "--train", f"{out}:{synthetic_root}:val", "--eval", f"{out}:{synthetic_root}:val", "--epochs", "1",
               script=cnn)
    assert fit.returncode == 0, fit.stderr[-2000:]
    first, chosen, best = (float(v) for v in re.search(r"first ([\d.]+) chosen ([\d.]+) .*best of 3 ([\d.]+)",
                                                        fit.stdout).groups())
    assert best <= chosen + 1e-6 and best <= first + 1e-6
    for extra in ((), ("--no-front",)):
        two = f"{out}:{synthetic_root}:val,{out}:{synthetic_root}:val"
        front = _run("front", "--train", two, "--eval", f"{out}:{synthetic_root}:val", "--front-axis", "0,0,1",
                     "--cnn-epochs", "1", "--epochs", "1", *extra, script=cnn)
        assert front.returncode == 0, front.stderr[-2000:]
        assert re.search(r"chosen ([\d.]+) .*best of 3", front.stdout), front.stdout
        assert ("label side's sign right on" in front.stdout) == (not extra)
    faces = _run("faces", "--train", str(synthetic_root), "--eval", str(synthetic_root), "--split", "val",
                 "--object", "flat_box", "--front-axis", "0,0,1", "--epochs", "1", script=cnn)
    assert faces.returncode == 0, faces.stderr[-2000:]
    assert re.search(r"flat_box: face told on [\d.]+% of \d+ held-out frames", faces.stdout), faces.stdout


def test_chooser_pair_scores_two_choosers_and_their_mean(synthetic_root, tiny_grid_checkpoint, tmp_path):
    from vihope.cli.chooser import main as chooser_main

    outs = []
    for seed in (0, 1):
        out = tmp_path / f"c{seed}.pt"
        assert chooser_main(["fit", "--checkpoint", str(tiny_grid_checkpoint), "--data", str(synthetic_root),
                             "--out", str(out), "--cells", "2", "--extent", "0.15", "--epochs", "1",
                             "--batch-size", "4", "--seed", str(seed), "--threads", "1"]) == 0
        outs.append(out)
    script = SCRIPT.with_name("chooser_pair.py")
    done = _run("--a", str(outs[0]), "--b", str(outs[1]), "--eval", f"{synthetic_root}:val", script=script)
    assert done.returncode == 0, done.stderr[-2000:]
    a, b, pair = (float(v) for v in re.search(r"a ([\d.]+) deg, b ([\d.]+), pair ([\d.]+)", done.stdout).groups())
    assert min(a, b, pair) >= 0 and re.search(r"pair - a: [+-][\d.]+ \+- [\d.]+ deg", done.stdout), done.stdout
    same = _run("--a", str(outs[0]), "--b", str(outs[0]), "--eval", f"{synthetic_root}:val", script=script)
    assert "b - a: +0.000 +- 0.000" in same.stdout and re.search(r"a ([\d.]+) deg, b \1, pair \1", same.stdout)
    plain = _run("--a", str(tiny_grid_checkpoint), "--b", str(outs[1]), "--eval", f"{synthetic_root}:val", script=script)
    assert plain.returncode != 0 and "holds no mode chooser" in plain.stderr


def test_pair_and_seed_scripts_take_a_label_side_chooser_and_refit_seeds(synthetic_root, tiny_grid_checkpoint,
                                                                         tmp_path):
    from vihope.checkpoint import load_model
    from vihope.cli.chooser import main as chooser_main

    common = ["--checkpoint", str(tiny_grid_checkpoint), "--data", str(synthetic_root), "--cells", "2", "--extent",
              "0.15", "--epochs", "1", "--batch-size", "4", "--threads", "1"]
    plain, side = tmp_path / "plain.pt", tmp_path / "side.pt"
    assert chooser_main(["fit", *common, "--out", str(plain)]) == 0
    assert chooser_main(["fit", *common, "--out", str(side), "--label-side", "--label-side-epochs", "1"]) == 0
    done = _run("--a", str(plain), "--b", str(side), "--eval", f"{synthetic_root}:val",
                script=SCRIPT.with_name("chooser_pair.py"))
    assert done.returncode == 0 and "b per object: box" in done.stdout, done.stderr[-2000:]
    four = tmp_path / "four.pt"                        # more candidates: the 3-candidate one sees the first three
    assert chooser_main(["fit", *common, "--out", str(four), "--candidates", "4"]) == 0
    done = _run("--a", str(plain), "--b", str(four), "--eval", f"{synthetic_root}:val",
                script=SCRIPT.with_name("chooser_pair.py"))
    assert done.returncode == 0 and re.search(r"b - a: [+-][\d.]+ \+- [\d.]+ deg", done.stdout), done.stderr[-2000:]
    seeds = SCRIPT.with_name("chooser_seeds.py")
    args = ["--data", str(synthetic_root), "--seeds", "1", "--epochs", "1", "--batch-size", "4", "--out-dir",
            str(tmp_path / "seeds"), "--eval", f"{synthetic_root}:val"]
    done = _run("--checkpoint", str(plain), *args, script=seeds)
    assert done.returncode == 0, done.stderr[-2000:]
    assert re.search(r"seed 1: [\d.]+ deg;.*\n.*all \(mean score\): [\d.]+ deg;", done.stdout), done.stdout
    assert load_model(tmp_path / "seeds" / "seed1.pt")[3]["mode_chooser"]["seed"] == 1
    done = _run("--checkpoint", str(side), "--baseline", str(plain), *args, script=seeds)   # CNNs shared, MLPs refit
    assert done.returncode == 0, done.stderr[-2000:]
    assert re.search(r"all \(mean score\): [\d.]+ deg; against the checkpoint's [+-][\d.]+ \+- [\d.]+; against the "
                     r"baseline's", done.stdout), done.stdout
    refit = load_model(tmp_path / "seeds" / "seed1.pt")[0].mode_chooser
    original = load_model(side)[0].mode_chooser
    assert all(torch.equal(a, b) for a, b in zip(refit.label_side.state_dict().values(),
                                                 original.label_side.state_dict().values()))
    acc = _run("--checkpoint", str(side), "--eval", f"{synthetic_root}:val",
               script=SCRIPT.with_name("label_side_accuracy.py"))
    assert acc.returncode == 0 and re.search(r"sign right [\d.]+% \(\|cos\| > 0.3: [\d.]+%\), cosine RMSE [\d.]+",
                                             acc.stdout), acc.stderr[-2000:]
    timed = _run("--checkpoint", str(side), "-n", "2", "--threads", "1", script=SCRIPT.with_name("chooser_latency.py"))
    assert timed.returncode == 0 and re.search(r"label-side CNNs \(2\): [\d.]+ ms warm, [\d.]+ ms evicted",
                                               timed.stdout), timed.stderr[-2000:]
    refused = _run("--checkpoint", str(plain), "--baseline", str(side), *args, script=seeds)
    assert refused.returncode != 0 and "--baseline needs a chooser without CNNs" in refused.stderr

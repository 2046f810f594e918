"""tools/exp_fig4.py on a short run (planar rig): the paper's Fig. 4 with the tracker's estimate."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "exp_fig4.py"


def test_fig4_rectified_within_3_percent_raw_falls_with_cosine(tmp_path):
    out = tmp_path / "fig4"
    r = subprocess.run([sys.executable, str(TOOL), "--period", "1.5", "--rate", "20",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["exp"] == "fig4" and res["rig"] == "planar" and res["pass"] and res["lost"] == 0
    assert res["frames"] == 61
    e = res["max_err"]
    assert e["alpha_eq26"] < 0.03 and e["alpha_eq27"] < 0.03
    assert e["alpha_raw"] > 0.4  # the raw ratio halves at 60 deg ...
    assert res["raw_vs_cos_max_abs"] < 0.05  # ... as the cosine of the angle
    assert e["alpha_raw_vs_true_raw"] < 0.02  # and the tracker measures it right
    # segmentation gives the raw ratio too; with the true rotation it rectifies (a reference)
    assert e["alpha_raw_seg"] > 0.4 and e["alpha_eq26_gt_rot"] < 0.1
    rows = list(csv.DictReader((tmp_path / "fig4.csv").open()))
    assert len(rows) == 61 and max(float(x["angle_deg"]) for x in rows) > 59.0
    assert "max |error|" in r.stdout and "eq. 26" in r.stdout
    if "matplotlib missing" not in r.stderr:
        assert (tmp_path / "fig4.png").stat().st_size > 10_000


def test_fig4_fails_when_out_of_tolerance(tmp_path):
    r = subprocess.run([sys.executable, str(TOOL), "--period", "0.5", "--rate", "20",
                        "--tolerance", "0.0001", "--out", str(tmp_path / "f")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert json.loads(r.stdout.strip().splitlines()[-1])["pass"] is False

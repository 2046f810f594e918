"""tools/bench_trackers.py runs (a tiny configuration): table, JSON line, plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "bench_trackers.py"


def test_bench_trackers_runs_and_reports(tmp_path):
    out = tmp_path / "bench.png"
    r = subprocess.run([sys.executable, str(TOOL), "--frames", "10", "--widths", "160",
                        "--trackers", "template/ic", "segmentation/gn", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["bench"] == "trackers" and res["frames"] == 10
    rows = {(x["tracker"], x["init"]): x for x in res["rows"]}
    assert set(rows) == {(t, i) for t in ("template/ic", "segmentation/gn")
                         for i in ("previous", "identity")}
    warm = rows[("template/ic", "previous")]
    assert warm["lost"] == 0 and warm["err_median_px"] < 0.2 and warm["ms_median"] > 0
    assert res["rotation_rectified_max_err"] < 0.03
    assert "template/ic" in r.stdout and "ms med" in r.stdout
    if "matplotlib missing" not in r.stderr:
        assert out.stat().st_size > 10_000

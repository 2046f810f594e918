"""Online statistics against numpy on the same samples, and the stage timer."""

import math
import time

import numpy as np
import pytest

from dvs_hw.stats import RunningStats, StageTimer, throttled


def test_welford_matches_numpy_and_percentiles_use_the_window():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(5.0, 2.0, 3000), rng.normal(50.0, 1.0, 1000)])
    st = RunningStats(window=1000)
    for v in x:
        st.add(float(v))
    assert st.count == 4000
    assert st.mean == pytest.approx(x.mean(), rel=1e-12)
    assert st.std == pytest.approx(x.std(ddof=1), rel=1e-9)
    assert st.rms == pytest.approx(math.sqrt(np.mean(x * x)), rel=1e-9)
    assert (st.min, st.max, st.last) == (x.min(), x.max(), x[-1])
    # percentiles over the last 1000 samples only (the recent behaviour of a long run)
    p50, p99 = st.percentiles(50, 99)
    assert p50 == pytest.approx(np.percentile(x[-1000:], 50))
    assert p99 == pytest.approx(np.percentile(x[-1000:], 99))
    s = st.summary(1e3, "p50", "max")
    assert list(s) == ["p50", "max"] and s["max"] == pytest.approx(x.max() * 1e3)


def test_empty_stats_are_none_not_nan():
    s = RunningStats().summary()
    assert s == {"count": 0, "mean": None, "std": None, "min": None, "max": None,
                 "p50": None, "p99": None}
    assert math.isnan(RunningStats().rms)


def test_stage_timer_and_throttle():
    t = StageTimer(("a", "b"))
    with t.section("a"):
        time.sleep(0.01)
    with t.section("b"):
        pass
    assert t.last["a"] >= 0.009 and t.last["b"] < t.last["a"]
    assert set(t.summary_ms("p50")) == {"a", "b"}
    ready = throttled(3600.0)
    assert ready() and not ready()

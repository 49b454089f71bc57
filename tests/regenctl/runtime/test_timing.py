"""Constant-memory duration statistics."""

import numpy as np
import pytest

from regenctl.runtime.timing import DurationStats, window_summary_us


def test_histogram_percentiles_match_exact_ones_to_bin_resolution():
    rng = np.random.default_rng(3)
    x = rng.lognormal(mean=np.log(100e-6), sigma=1.0, size=20000)
    st = DurationStats(keep_recent=False)
    for v in x:
        st.add(float(v))
    for q in (50, 99, 99.9):
        assert st.percentile(q) == pytest.approx(np.percentile(x, q), rel=0.04)
    assert st.max_s == pytest.approx(x.max())
    assert st.count == x.size


def test_negative_and_huge_durations_are_counted_not_lost():
    st = DurationStats()
    st.add(-1e-6)
    st.add(100.0)
    assert st.count == 2
    assert st.max_s == 100.0
    assert st.percentile(100) == 100.0


def test_recent_window_is_taken_once():
    st = DurationStats()
    for v in (1e-6, 2e-6, 3e-6):
        st.add(v)
    w = st.take_recent()
    assert w == [1e-6, 2e-6, 3e-6]
    assert st.take_recent() == []
    s = window_summary_us(w)
    assert s == {"p50_us": 2.0, "p99_us": 3.0, "max_us": 3.0}

"""The minimum-jerk correction is one linear map per window length, solved once and kept."""

from __future__ import annotations

import numpy as np
import pytest

from planning.replan import correction
from planning.replan.corrections import _correction_solve


@pytest.mark.parametrize("n", [1, 2, 3, 7, 40, 160, 261])
def test_the_cached_correction_is_the_kkt_solution(n):
    """G_n (δp₀; δv₀; δa₀) equals the KKT solve of the same offset, on every axis."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        dp0, dv0, da0 = rng.normal(size=(3, 3)) * [[2.0], [1.0], [3.0]]
        got = correction(0.05, n, dp0, dv0, da0)
        want = _correction_solve(0.05, n, dp0, dv0, da0)
        for g, w in zip(got, want, strict=True):
            assert g.shape == (n + 1, 3)
            assert np.allclose(g, w, rtol=1e-9, atol=1e-9)


def test_a_correction_returned_is_the_callers_own():
    """The kept map is never handed out: writing into one result leaves the next intact."""
    dp, dv, da = correction(0.05, 30, np.ones(3), np.zeros(3), np.zeros(3))
    first = dp.copy()
    dp[:] = 99.0
    dv[:] = 99.0
    again, _, _ = correction(0.05, 30, np.ones(3), np.zeros(3), np.zeros(3))
    assert np.array_equal(again, first)
    assert again[0] == pytest.approx(np.ones(3)) and np.allclose(again[-1], 0.0, atol=1e-9)

"""world/telemetry.py: the telemetry's stated resolution and rate, in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from world.telemetry import TelemetryRates, block_factor, coarse_belief


def test_block_factor_keeps_every_side_within_grid_max():
    """ceil(max side / grid_max): 100 cells whole, 560 in blocks of 5 (112 a side)."""
    assert block_factor((100, 100)) == 1
    assert block_factor((560, 560)) == 5
    assert block_factor((60, 130), 64) == 3
    with pytest.raises(ValueError, match="grid_max"):
        block_factor((10, 10), 0)


def test_a_uniform_belief_sums_to_factor_squared_cells_a_block():
    """A uniform belief over ny x nx cells: each whole block holds f^2 / n, the partial last
    row and column of blocks what is left of the grid; the sum stays 1."""
    ny, nx, f = 10, 7, 3
    b = np.full((ny, nx), 1.0 / (ny * nx))
    c = coarse_belief(b, f)
    assert c.shape == (4, 3)
    np.testing.assert_allclose(c[:3, :2], f * f / (ny * nx))
    np.testing.assert_allclose(c[3, :2], 1 * f / (ny * nx))      # 1 row left
    np.testing.assert_allclose(c[:3, 2], f * 1 / (ny * nx))      # 1 column left
    np.testing.assert_allclose(c[3, 2], 1 / (ny * nx))
    assert abs(c.sum() - 1.0) < 1e-15
    np.testing.assert_array_equal(coarse_belief(b, 1), b)


def test_the_default_rate_is_one_belief_a_step_in_turn():
    """every = M: agent j at the steps k with (k - j) % M == 0, so each step carries exactly
    one agent's belief, agent k mod M's."""
    r = TelemetryRates()
    assert r.period(1) == 1 and r.period(2) == 2 and r.period(16) == 16
    for m in (1, 2, 5, 16):
        for k in range(40):
            assert [j for j in range(m) if r.belief_due(k, j, m)] == [k % m]
    assert TelemetryRates(every=3).period(64) == 3
    assert [k for k in range(10) if TelemetryRates(every=3).belief_due(k, 1, 64)] == [1, 4, 7]


def test_rates_parse_and_name_what_is_allowed():
    """GRID_MAX[:EVERY]; bad values name the value and what is allowed."""
    assert TelemetryRates.parse("64:2") == TelemetryRates(64, 2)
    assert TelemetryRates.parse("32") == TelemetryRates(32, 0)
    assert TelemetryRates.parse(TelemetryRates(9, 3).to_text()) == TelemetryRates(9, 3)
    for bad in ("x", "1:2:3", "0:1", "8:-1", ""):
        with pytest.raises(ValueError, match="allowed"):
            TelemetryRates.parse(bad)

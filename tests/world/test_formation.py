"""The team's start formations (world/core.py start_poses, team.formation): the line along
the south edge and the grid of blocks over the area, against their closed forms; the
grid's refusal of a spacing; the default scenario's hash unchanged by the new field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.launch.study import config_hash
from world.core import start_poses
from world.scenario import ConfigError, Scenario, with_overrides


def _poses(**overrides) -> np.ndarray:
    return start_poses(with_overrides(Scenario(), overrides))


def test_the_line_is_the_default_and_unchanged():
    """Two UAVs, no spacing: at 1/3 and 2/3 of the width, team.start_y north, heading north;
    with a spacing, that far apart around the centre."""
    np.testing.assert_allclose(_poses(), [[1000 / 3, 100.0, math.pi / 2],
                                          [2000 / 3, 100.0, math.pi / 2]])
    np.testing.assert_allclose(_poses(**{"team.agents": 3, "team.spacing": 40.0})[:, 0],
                               [460.0, 500.0, 540.0])


@pytest.mark.parametrize(("m", "width", "height", "cols", "rows"),
                         [(1, 1000.0, 1000.0, 1, 1), (4, 1000.0, 1000.0, 2, 2),
                          (9, 1200.0, 1200.0, 3, 3), (8, 2000.0, 1000.0, 4, 2),
                          (16, 1000.0, 1000.0, 4, 4)])
def test_a_full_grid_puts_one_uav_at_each_block_centre(m, width, height, cols, rows):
    """c = ceil(sqrt(M W / H)) columns, r = ceil(M / c) rows: every block of W / c x H / r
    holds one UAV at its centre, row by row from the south-west."""
    p = _poses(**{"team.agents": m, "team.formation": "grid", "grid.width": width,
                  "grid.height": height})
    bw, bh = width / cols, height / rows
    expect = [(bw * (c + 0.5), bh * (r + 0.5)) for r in range(rows) for c in range(cols)]
    np.testing.assert_allclose(p[:, :2], expect)
    assert np.all(p[:, 2] == math.pi / 2)


def test_a_last_row_that_is_not_full_is_centred():
    """Five UAVs on 1 km x 1 km: three columns, two rows; the second row's two UAVs sit
    centred, half a block in from each side."""
    p = _poses(**{"team.agents": 5, "team.formation": "grid"})
    bw = 1000.0 / 3
    np.testing.assert_allclose(p[:3, :2], [[bw / 2, 250.0], [1.5 * bw, 250.0],
                                           [2.5 * bw, 250.0]])
    np.testing.assert_allclose(p[3:, :2], [[bw, 750.0], [2 * bw, 750.0]])
    assert np.all((p[:, 0] > 0) & (p[:, 0] < 1000.0) & (p[:, 1] > 0) & (p[:, 1] < 1000.0))


def test_a_spacing_means_nothing_in_a_grid():
    with pytest.raises(ConfigError, match=r"team.spacing = 40.0 m means nothing with "
                                          r"team.formation = 'grid'"):
        with_overrides(Scenario(), {"team.formation": "grid", "team.spacing": 40.0})
    with pytest.raises(ConfigError, match=r"team.formation = 'ring': must be one of 'line', "
                                          r"'grid'"):
        with_overrides(Scenario(), {"team.formation": "ring"})


def test_the_default_formation_keeps_stored_studies_resumable():
    """The field at its default leaves the config hash as it was (bfd2014c92af)."""
    assert config_hash(Scenario()) == "bfd2014c92af"
    assert config_hash(with_overrides(Scenario(), {"team.formation": "grid"})) != "bfd2014c92af"

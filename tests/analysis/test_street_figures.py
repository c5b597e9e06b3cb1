"""``figures streets``: the belief spreading along the streets after a sighting, against
simulated true vehicles."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.launch.cli import main
from analysis.street_figures import spread
from world.scenario import load_scenario
from world.streets import street_mask

STREETS = load_scenario("scenarios/streets.toml")


def test_spread_keeps_the_truth_and_the_street_filter_on_the_streets():
    res = spread(STREETS, times=(0, 5, 12), vehicles=80, wide_q=100.0)
    mask = street_mask(STREETS)
    for name in ("truth", "streets", "streets_wide"):
        b = res["beliefs"][name]
        assert b.shape == (3, *mask.shape)
        np.testing.assert_allclose(b.sum(axis=(1, 2)), 1.0, atol=1e-9)
        assert np.all(b[:, mask == 0] == 0.0), name
    free = res["beliefs"]["random_walk"]
    assert free[-1][mask == 0].sum() > 0.3       # the free walk leaves the streets
    for sc in res["scores"].values():
        assert sc["in_95"][0] > 0.85              # the sighting's own belief is calibrated
        assert all(0.0 <= v <= 1.0 for v in sc["in_95"] + sc["within_25m"])
        assert sc["area_95_m2"][2] > sc["area_95_m2"][0]
    # the wider walk covers more of the vehicles than the paper-like narrow one
    assert res["scores"]["streets_wide"]["in_95"][2] >= res["scores"]["streets"]["in_95"][2]
    again = spread(STREETS, times=(0, 5, 12), vehicles=80, wide_q=100.0)
    np.testing.assert_array_equal(again["beliefs"]["truth"], res["beliefs"]["truth"])


@pytest.mark.slow
def test_figures_streets_writes_the_figure_and_its_scores(tmp_path, capsys):
    out = tmp_path / "streets"
    assert main(["figures", "streets", "--out", str(out), "--vehicles", "40",
                 "--wide-q", "0"]) == 0
    assert (out / "streets_spread.png").stat().st_size > 10_000
    data = json.loads((out / "streets_spread.json").read_text())
    assert set(data["scores"]) == {"streets", "random_walk"} and data["wide_q"] is None
    assert data["times"] == [0, 10, 30, 60]
    assert "streets in 95 %" in capsys.readouterr().out
    assert main(["figures", "streets", "--out", str(out), "--wide-q", "-3"]) == 2
    assert "--wide-q = -3.0" in capsys.readouterr().err


def test_figures_streets_refuses_bad_options(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["figures", "streets", "--out", str(tmp_path), "--vehicles", "0"])
    assert exit_.value.code == 2
    assert "--vehicles" in capsys.readouterr().err
    assert main(["figures", "streets", "--out", str(tmp_path), "--scenario",
                 str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert main(["figures", "streets", "--out", str(tmp_path), "--filter-seeds", "-1"]) == 2
    assert "--filter-seeds = -1" in capsys.readouterr().err

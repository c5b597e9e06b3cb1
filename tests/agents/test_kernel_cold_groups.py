"""agents.kernels.cold_groups: which compilation groups a process would compile rather than
load, from the cache's stamps (what an agent tells the user on a first run)."""

from __future__ import annotations

from agents.kernels import compile as kc


def test_cold_groups_are_those_without_todays_stamp(monkeypatch):
    """A group is cold when its stamp does not name today's sources, unless every kernel of
    it is skipped; warm_up's own stamps make the cache warm."""
    stamped = {0: False, 1: True}
    monkeypatch.setattr(kc, "_stamped",
                        lambda path, skip=(): stamped[int(path.rsplit("-", 1)[1])])
    assert kc.cold_groups() == [0]
    assert kc.cold_groups(skip=set(kc._GROUPS[0])) == []
    stamped[1] = False
    assert kc.cold_groups(skip={"predict_road"}) == [0, 1]
    assert kc.cold_groups(skip=set(kc._GROUPS[1])) == [0]


def test_after_a_warm_up_no_group_is_cold():
    """warm_up stamps each group it compiled or loaded: then no group is cold."""
    kc.warm_up()
    assert kc.cold_groups() == []


def test_a_warm_up_that_skips_kernels_makes_its_group_warm_for_that_skip(tmp_path, monkeypatch):
    """A run that skips kernels it never calls (the default team: the street walk's and the
    range sensor's) stamps their group as cached without them: the next such run finds it
    warm (it said it was compiling on every run before), a run that needs them does not."""
    monkeypatch.setattr(kc, "_warm_stamp", lambda g: str(tmp_path / f"kernels-warm-{g}"))
    monkeypatch.setattr(kc, "_warm_group", lambda g, names: None)
    monkeypatch.setattr(kc, "_lock_path", lambda g: str(tmp_path / f"lock-{g}"))
    skip = {"predict_road", "horizon_bound_range"}
    assert kc.cold_groups(skip) == [0, 1]
    kc.warm_up(skip=skip)
    assert kc.cold_groups(skip) == []
    assert kc.cold_groups(skip | {"track"}) == []
    assert kc.cold_groups({"predict_road"}) == [1] and kc.cold_groups() == [1]
    kc.warm_up()
    assert kc.cold_groups() == [] and kc.cold_groups(skip) == []

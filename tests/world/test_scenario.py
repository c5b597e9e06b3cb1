"""Tests of world.scenario: defaults, TOML round trip, validation messages and overrides."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest

from world.footprint import footprint_corners
from world.kinematics import roll_angle
from world.scenario import (
    ConfigError,
    GridParams,
    Scenario,
    SensorParams,
    TargetParams,
    UAVParams,
    WorldParams,
    dump_scenario,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)

DEFAULT_TOML = Path(__file__).parents[2] / "scenarios" / "default.toml"


def _non_default() -> Scenario:
    """A scenario differing from the defaults in every section."""
    return Scenario(
        seed=12345,
        world=WorldParams(dt=0.5, gravity=9.80665),
        grid=GridParams(x0=-500.0, y0=250.5, width=2000.0, height=750.0, cell=2.5),
        uav=UAVParams(speed=25.0, altitude=150.0, max_turn_rate=0.15, fov=0.6),
        sensor=SensorParams(kind="range", p_miss=0.0, sigma_bearing=0.1 + 0.2,
                            sigma_range=1e-5),
        target=TargetParams(q=0.0),
    )


def test_defaults_equal_table1():
    """Scenario() has the paper's Table 1 values."""
    s = Scenario()
    assert s.world.dt == 1.0
    assert s.uav.speed == 20.0
    assert s.uav.altitude == 100.0
    assert s.uav.max_turn_rate == 0.2
    assert s.uav.fov == pytest.approx(math.pi / 4, rel=1e-15)
    assert s.sensor.p_miss == 0.1
    assert s.sensor.kind == "bearing"
    assert s.sensor.sigma_bearing == 0.05
    assert s.sensor.sigma == 0.05
    assert s.target.model == "random_walk"
    assert s.target.q == 10.0
    assert s.world.gravity == 9.81


def test_scenario_is_frozen():
    """Scenario sections are immutable."""
    s = Scenario()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.uav.speed = 30.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3  # type: ignore[misc]


def test_ints_are_coerced_to_float():
    """An integer given for a float field is stored as a float."""
    s = scenario_from_dict({"uav": {"speed": 25}, "grid": {"cell": 10}})
    assert isinstance(s.uav.speed, float) and s.uav.speed == 25.0
    assert isinstance(s.grid.cell, float)
    assert s.grid.nx == 100 and s.grid.ny == 100


def test_sigma_follows_kind():
    """SensorParams.sigma is sigma_bearing for a bearing sensor and sigma_range for range."""
    assert SensorParams(kind="range", sigma_range=7.0).sigma == 7.0
    assert SensorParams(kind="bearing", sigma_bearing=0.2).sigma == 0.2


@pytest.mark.parametrize("make", [Scenario, _non_default], ids=["default", "non-default"])
def test_dump_parse_round_trip(make):
    """dump_scenario -> tomllib -> scenario_from_dict gives back an equal Scenario."""
    s = make()
    text = dump_scenario(s)
    data = tomllib.loads(text)
    assert data == scenario_to_dict(s)
    assert scenario_from_dict(data) == s


@pytest.mark.parametrize("make", [Scenario, _non_default], ids=["default", "non-default"])
def test_load_scenario_from_tmp_file(make, tmp_path):
    """load_scenario reads a dumped file back into an equal Scenario."""
    s = make()
    path = tmp_path / "scn.toml"
    path.write_text(dump_scenario(s))
    assert load_scenario(path) == s
    assert load_scenario(str(path)) == s


def test_partial_toml_fills_defaults(tmp_path):
    """Keys missing from the file take their defaults."""
    path = tmp_path / "partial.toml"
    path.write_text("seed = 7\n[sensor]\np_miss = 0.25\n")
    s = load_scenario(path)
    assert s.seed == 7
    assert s.sensor.p_miss == 0.25
    assert s.uav == UAVParams()
    assert s.grid == GridParams()


def test_dump_documents_fields():
    """The dumped TOML has one table per section and comments with meaning and unit."""
    text = dump_scenario(Scenario())
    for table in ("[world]", "[grid]", "[uav]", "[sensor]", "[target]"):
        assert table in text
    assert "# constant airspeed V [m/s]" in text


BAD = [
    ({"sensor": {"p_miss": 1.5}}, ["sensor.p_miss", "1.5", "[0, 1)"]),
    ({"sensor": {"p_miss": 1.0}}, ["sensor.p_miss", "1.0", "[0, 1)"]),
    ({"sensor": {"p_miss": -0.1}}, ["sensor.p_miss", "-0.1", "[0, 1)"]),
    ({"uav": {"speed": -1}}, ["uav.speed", "-1", "(0, 200]"]),
    ({"uav": {"speed": 0.0}}, ["uav.speed", "0.0", "(0, 200]"]),
    ({"uav": {"fov": math.pi}}, ["uav.fov", "3.14159", "(0, 3.14159)"]),
    ({"world": {"dt": float("nan")}}, ["world.dt", "nan", "(0, 60]"]),
    ({"world": {"dt": float("inf")}}, ["world.dt", "inf", "(0, 60]"]),
    ({"sensor": {"kind": "lidar"}}, ["sensor.kind", "'lidar'", "'bearing'", "'range'"]),
    ({"target": {"model": "levy"}}, ["target.model", "'levy'", "'random_walk'"]),
    ({"target": {"q": -2.0}}, ["target.q", "-2.0", "[0, inf)"]),
    ({"grid": {"cell": 7.0}}, ["grid.width", "1000", "grid.cell", "7", "multiple"]),
    ({"grid": {"cell": 0.1}}, ["grid.width", "4096", "grid.cell", "0.1"]),
    ({"sensor": {"pmiss": 0.2}}, ["sensor.pmiss", "p_miss", "sigma_bearing"]),
    ({"colour": "red"}, ["colour", "seed"]),
    ({"uav": {"speed": "fast"}}, ["uav.speed", "'fast'", "number", "(0, 200]"]),
    ({"uav": {"speed": True}}, ["uav.speed", "True", "number"]),
    ({"sensor": {"p_miss": False}}, ["sensor.p_miss", "False", "number"]),
    ({"seed": True}, ["seed", "True", "integer"]),
    ({"seed": 1.5}, ["seed", "1.5", "integer"]),
    ({"seed": -1}, ["seed", "-1", "[0, "]),
    ({"sensor": {"kind": 3}}, ["sensor.kind", "3", "string"]),
    ({"uav": 5}, ["uav", "5", "table"]),
    ({"uav": {"speed": [20.0]}}, ["uav.speed", "[20.0]", "number"]),
]
BAD_IDS = ["p_miss-1.5", "p_miss-1", "p_miss-neg", "speed-neg", "speed-zero", "fov-pi", "dt-nan",
           "dt-inf", "kind-lidar", "model-levy", "q-neg", "cell-not-dividing", "too-many-cells",
           "unknown-sensor-key", "unknown-top-key", "string-for-number", "bool-for-number",
           "bool-for-p_miss", "bool-for-int", "float-for-int", "seed-neg", "int-for-string",
           "section-not-table", "list-for-number"]


@pytest.mark.parametrize("data, needles", BAD, ids=BAD_IDS)
def test_bad_values_raise_config_error_naming_field(data, needles):
    """A bad value raises ConfigError naming the dotted field, the value and what is allowed."""
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data)
    msg = str(exc.value)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"


def test_config_error_is_value_error():
    """ConfigError is a ValueError."""
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize("text, needles", [
    ("[sensor]\np_miss = 1.5\n", ["sensor.p_miss", "1.5", "[0, 1)"]),
    ("[sensor]\npmiss = 0.2\n", ["sensor.pmiss"]),
    ('[uav]\nspeed = "20"\n', ["uav.speed", "'20'", "number"]),
    ("[uav]\nspeed = true\n", ["uav.speed", "True", "number"]),
    ("[world]\ndt = nan\n", ["world.dt", "nan"]),
], ids=["p_miss", "unknown-key", "string", "bool", "nan"])
def test_bad_toml_file_values(tmp_path, text, needles):
    """Bad values read from a TOML file raise ConfigError naming the field."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    for needle in needles:
        assert needle in str(exc.value)


def test_missing_file_raises_config_error(tmp_path):
    """A missing scenario file raises ConfigError naming the path."""
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="does not exist") as exc:
        load_scenario(path)
    assert "nope.toml" in str(exc.value)


def test_invalid_toml_raises_config_error(tmp_path):
    """A file that is not valid TOML raises ConfigError naming the path."""
    path = tmp_path / "broken.toml"
    path.write_text("[uav\nspeed = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as exc:
        load_scenario(path)
    assert "broken.toml" in str(exc.value)


def test_with_overrides_dotted_key():
    """with_overrides replaces dotted fields and leaves the original and the rest untouched."""
    base = Scenario()
    s = with_overrides(base, {"sensor.p_miss": 0.2, "uav.speed": 25, "seed": 9})
    assert s.sensor.p_miss == 0.2
    assert s.uav.speed == 25.0
    assert s.seed == 9
    assert s.grid == base.grid and s.target == base.target
    assert base.sensor.p_miss == 0.1
    assert with_overrides(base, {}) == base


@pytest.mark.parametrize("key", ["sensor.pmiss", "radar.p_miss", "sensor.p_miss.x", "speed"],
                         ids=["typo", "unknown-section", "too-deep", "missing-section"])
def test_with_overrides_rejects_unknown_keys(key):
    """with_overrides raises ConfigError naming an unknown dotted key."""
    with pytest.raises(ConfigError) as exc:
        with_overrides(Scenario(), {key: 0.2})
    assert key in str(exc.value)


def test_with_overrides_validates_values():
    """An out-of-range override raises ConfigError naming the field."""
    with pytest.raises(ConfigError, match=r"uav\.speed"):
        with_overrides(Scenario(), {"uav.speed": -1.0})


@pytest.mark.parametrize("data", [
    {"uav": {"max_turn_rate": 2.0}},
    {"uav": {"max_turn_rate": 1.5}},
    {"uav": {"max_turn_rate": 0.2, "speed": 200.0, "fov": 2.0}},
    {"uav": {"max_turn_rate": 0.2}, "world": {"gravity": 0.5}},
], ids=["rate-2", "rate-1.5", "fast-wide", "low-gravity"])
def test_roll_plus_half_fov_must_stay_below_horizon(data):
    """max roll + fov/2 >= pi/2 raises ConfigError naming uav.max_turn_rate."""
    with pytest.raises(ConfigError, match=r"uav\.max_turn_rate"):
        scenario_from_dict(data)


def test_roll_check_accepts_bounded_footprint():
    """A scenario that passes the roll check gives a bounded footprint at full bank."""
    s = scenario_from_dict({"uav": {"max_turn_rate": 1.0}})  # roll 1.115 + fov/2 0.393 < pi/2
    phi = float(roll_angle(s.uav.max_turn_rate, s.uav.speed, s.world.gravity))
    assert phi + s.uav.fov / 2 < math.pi / 2
    for sign in (1.0, -1.0):
        c = footprint_corners([0.0, 0.0, 0.0], sign * phi, s.uav.altitude, s.uav.fov)
        assert c.shape == (4, 2)


def test_default_toml_loads():
    """scenarios/default.toml (if present) loads into a valid Scenario."""
    if not DEFAULT_TOML.exists():
        pytest.skip(f"{DEFAULT_TOML} not written yet")
    s = load_scenario(DEFAULT_TOML)
    assert isinstance(s, Scenario)
    assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s


# --- a team of different sensors and platforms ([[team.members]]) -----------------------------

MIXED_TOML = """
[sensor]
sigma_range = 7.0

[team]
agents = 3

[[team.members]]
kind = "range"

[[team.members]]
altitude = 150.0
speed = 25.0

[[team.members]]
kind = "range"
sigma = 3.0
p_miss = 0.2
"""


def test_members_fill_what_they_leave_out_from_sensor_and_uav(tmp_path):
    """A member takes the [sensor] and [uav] values it does not name (the noise of its own
    kind); the team's platforms and sensor descriptions follow the members."""
    from world.core import sensor_spec

    path = tmp_path / "mixed.toml"
    path.write_text(MIXED_TOML)
    sc = load_scenario(path)
    m = sc.team.members
    assert [x.kind for x in m] == ["range", "bearing", "range"]
    assert [x.sigma for x in m] == [7.0, 0.05, 3.0]
    assert [x.p_miss for x in m] == [0.1, 0.1, 0.2]
    assert sc.platform(1).speed == 25.0 and sc.platform(1).altitude == 150.0
    assert sc.platform(0) == dataclasses.replace(sc.uav)              # the [uav] values
    assert sc.platform(1).max_turn_rate == sc.uav.max_turn_rate       # the team's bound
    spec = sensor_spec(sc, 2)
    assert (spec.kind, spec.sigma, spec.p_miss, spec.altitude) == ("range", 3.0, 0.2, 100.0)
    again = tmp_path / "again.toml"
    again.write_text(dump_scenario(sc))
    assert "[[team.members]]" in again.read_text() and load_scenario(again) == sc


def test_a_team_without_members_is_homogeneous():
    """No [[team.members]]: every UAV has the scenario's [sensor] and [uav] (today's team),
    and the dumped scenario says so (an empty list of members)."""
    sc = Scenario()
    assert sc.team.members == () and sc.platform(1) is sc.uav
    assert sc.sensor_of(0).kind == sc.sensor.kind and sc.sensor_of(0).sigma == sc.sensor.sigma
    assert "members = []" in dump_scenario(sc) and "\n[[team.members]]" not in dump_scenario(sc)


@pytest.mark.parametrize(("members", "needles"), [
    ([{}], ["team.members", "1 [[team.members]] tables", "team.agents = 2"]),
    ([{"kind": "sonar"}, {}], ["team.members[0].kind = 'sonar'", "'bearing', 'range'"]),
    ([{}, {"speed": -1.0}], ["team.members[1].speed = -1.0", "(0, 200]"]),
    ([{}, {"colour": "red"}], ["team.members[1].colour", "allowed"]),
    ([{}, {"sigma": 2.0}], ["team.members[1].sigma = 2.0", "bearing"]),
    ([{}, {"speed": 150.0}], ["team.members[1].speed = 150.0", "horizon"]),
    ("range", ["team.members = 'range'", "list of tables"]),
], ids=["count", "kind", "speed", "unknown", "bearing-sigma", "roll", "not-a-list"])
def test_bad_members_name_the_member_and_the_field(members, needles):
    """A bad member is refused naming its index, the field, the value and what is allowed."""
    with pytest.raises(ConfigError) as err:
        with_overrides(Scenario(), {"team.members": members})
    assert all(n in str(err.value) for n in needles), str(err.value)


@pytest.mark.parametrize("path", sorted(DEFAULT_TOML.parent.glob("*.toml")),
                         ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path):
    """Every scenario file in scenarios/ loads, and round-trips through its dump."""
    s = load_scenario(path)
    assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s
    if path.stem == "mixed":
        assert [m.kind for m in s.team.members] == ["bearing", "range"]
    if path.stem == "streets_town":      # 7 streets, joined into one network with a loop
        from world.streets import street_network

        net = street_network(s)
        assert len(s.target.streets) == 7 and len(net.edges) == len(net.nodes) == 14


# --- targets on streets ---------------------------------------------------------------------

STREETS = {"model": "streets",
           "streets": [{"x0": 0.0, "y0": 100.0, "x1": 1000.0, "y1": 100.0},
                       {"x0": 500.0, "y0": 0.0, "x1": 500.0, "y1": 1000.0}]}


def test_a_street_map_round_trips_and_keeps_old_hashes():
    """[[target.streets]] dump and load back equal; a scenario that leaves every street
    field at its default hashes as before the fields existed (its studies resume)."""
    from analysis.launch.study import config_hash

    s = scenario_from_dict({"target": {**STREETS, "speed": 8.0, "turn_back": 0.0,
                                       "turn_straight": 0.6}})
    assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s
    assert "[[target.streets]]" in dump_scenario(s)
    assert [(st.x0, st.y1) for st in s.target.streets] == [(0.0, 100.0), (500.0, 1000.0)]
    assert config_hash(Scenario()) == "bfd2014c92af"     # the hash before streets existed
    assert config_hash(s) != config_hash(Scenario())


@pytest.mark.parametrize(("target", "needles"), [
    ({"turn_left": 0.5}, ["turn_straight + turn_left", "1.3", "sum to 1"]),
    ({"streets": STREETS["streets"]}, ["target.streets", "target.model = 'random_walk'"]),
    ({"model": "streets", "streets": [{"x0": 1.0, "x1": 1.0}]},
     ["target.streets[0].x1", "no length"]),
    ({"model": "streets", "streets": [{"x0": 0.0, "x1": 1200.0}]},
     ["target.streets[0]", "(1200.0, 0.0)", "outside the area"]),
    ({"model": "streets", "street_spacing": 2500.0}, ["target.street_spacing", "2500.0",
                                                      "no street"]),
    ({"model": "streets", "street_width": 1.0}, ["target.street_width", "1.0", "grid.cell"]),
    ({"filter_model": "kalman"}, ["target.filter_model", "'kalman'", "'truth'"]),
    ({"model": "streets", "speed": -1.0}, ["target.speed", "-1.0"]),
], ids=["turns-sum", "streets-without-model", "no-length", "outside", "spacing", "width",
        "filter-model", "speed"])
def test_bad_street_values_name_the_field(target, needles):
    with pytest.raises(ConfigError) as err:
        scenario_from_dict({"target": target})
    assert all(n in str(err.value) for n in needles), str(err.value)

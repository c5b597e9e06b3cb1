"""The scenario: every parameter of a run, in one place, typed, documented and validated.

A scenario is a tree of frozen dataclasses. Each field carries its unit, its meaning and its
allowed range in ``dataclasses.field(metadata=...)``; :func:`load_scenario` reads TOML
(``scenarios/default.toml``), :func:`dump_scenario` writes it back, and any bad value raises
:class:`ConfigError` naming the field (dotted path), the value and what is allowed.

The defaults are the paper's Table 1: dt = 1 s, V = 20 m/s, h = 100 m,
|u| <= 0.2 rad/s, camera field of view pi/4 rad, P_miss = 0.1, bearing noise 0.05 rad, target
random walk with q = 10 m^2 per step per axis.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from world.catalogue import COUPLINGS, SENSOR_KINDS, coupling_for, strategy_names

__all__ = [
    "CommsParams",
    "ConfigError",
    "FaultParams",
    "GridParams",
    "MemberParams",
    "PlannerParams",
    "RunParams",
    "Scenario",
    "SensorParams",
    "StreetParams",
    "TargetParams",
    "TeamParams",
    "UAVParams",
    "WorldParams",
    "dump_scenario",
    "load_scenario",
    "read_toml",
    "scenario_from_dict",
    "scenario_to_dict",
    "with_overrides",
]


class ConfigError(ValueError):
    """A scenario value is missing, of the wrong type or out of its allowed range."""


def _f(default: Any, unit: str, doc: str, *, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False, hi_open: bool = False,
       choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None):
    """A documented, range-checked dataclass field (``choices``: the allowed strings, or a
    function giving them, read when a value is checked: a registry)."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "lo": lo, "hi": hi,
                                            "lo_open": lo_open, "hi_open": hi_open,
                                            "choices": choices})


def field_choices(meta: Mapping[str, Any]) -> tuple[str, ...] | None:
    """The allowed strings of a field (its metadata), or None."""
    choices = meta.get("choices")
    return choices() if callable(choices) else choices


def _allowed(meta: Mapping[str, Any]) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in field_choices(meta))
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    right = ")" if meta.get("hi_open") else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    if lo is None:
        left = "("
    if hi is None:
        right = ")"
    return f"in {left}{lo_s}, {hi_s}{right}"


def _check_value(path: str, value: Any, typ: Any, meta: Mapping[str, Any]) -> Any:
    """Coerce ``value`` to ``typ`` and check its range; raise ConfigError naming ``path``."""
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {value!r}: must be true or false")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} = {value!r}: must be an integer {_allowed(meta)}")
        out: Any = value
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path} = {value!r}: must be a number{unit} {_allowed(meta)}")
        out = float(value)
        if not math.isfinite(out):
            raise ConfigError(f"{path} = {value!r}: must be finite, {_allowed(meta)}")
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} = {value!r}: must be a string, {_allowed(meta)}")
        out = value
    else:  # pragma: no cover - a programming error in this module
        raise TypeError(f"unsupported field type {typ!r} for {path}")
    choices = field_choices(meta)
    if choices is not None and out not in choices:
        raise ConfigError(f"{path} = {value!r}: must be {_allowed(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (out < lo or (meta.get("lo_open") and out == lo)):
        raise ConfigError(f"{path} = {value!r}{unit}: must be {_allowed(meta)}")
    if hi is not None and (out > hi or (meta.get("hi_open") and out == hi)):
        raise ConfigError(f"{path} = {value!r}{unit}: must be {_allowed(meta)}")
    return out


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of a config class, evaluated once: evaluating them at every
    construction dominated building a study's thousands of scenarios."""
    return typing.get_type_hints(cls)


class _Section:
    """Mixin: validate every field of a frozen dataclass section after construction."""

    _path: typing.ClassVar[str] = ""

    def __post_init__(self) -> None:
        hints = _type_hints(type(self))
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            typ = hints[f.name]
            if dataclasses.is_dataclass(typ) or typing.get_origin(typ) is tuple:
                continue          # a section, or a list of tables: validated when built
            value = _check_value(f"{self._path}.{f.name}".lstrip("."), getattr(self, f.name),
                                 typ, f.metadata)
            object.__setattr__(self, f.name, value)
        self._check()

    def _check(self) -> None:
        """Cross-field checks of a section (override)."""


@dataclass(frozen=True)
class WorldParams(_Section):
    """Simulation clock and physical constants."""

    _path: typing.ClassVar[str] = "world"
    dt: float = _f(1.0, "s", "time step", lo=0.0, lo_open=True, hi=60.0)
    gravity: float = _f(9.81, "m/s^2", "gravitational acceleration g (Eq. 25)",
                        lo=0.0, lo_open=True)


@dataclass(frozen=True)
class GridParams(_Section):
    """The rectangular search area and its grid of cells (the agents' belief)."""

    _path: typing.ClassVar[str] = "grid"
    x0: float = _f(0.0, "m", "west edge of the area")
    y0: float = _f(0.0, "m", "south edge of the area")
    width: float = _f(1000.0, "m", "east-west extent", lo=0.0, lo_open=True)
    height: float = _f(1000.0, "m", "north-south extent", lo=0.0, lo_open=True)
    cell: float = _f(5.0, "m", "side of a square cell", lo=0.0, lo_open=True)

    def _check(self) -> None:
        for name, extent in (("width", self.width), ("height", self.height)):
            n = extent / self.cell
            if abs(n - round(n)) > 1e-9 * max(1.0, n):
                raise ConfigError(f"grid.{name} = {extent!r} m: must be a whole multiple of "
                                  f"grid.cell = {self.cell!r} m")
            if round(n) > 4096:
                raise ConfigError(f"grid.{name} = {extent!r} m: at most 4096 cells per axis "
                                  f"(grid.cell = {self.cell!r} m gives {round(n)})")

    @property
    def nx(self) -> int:
        """Number of cells along x (east)."""
        return round(self.width / self.cell)

    @property
    def ny(self) -> int:
        """Number of cells along y (north)."""
        return round(self.height / self.cell)


@dataclass(frozen=True)
class UAVParams(_Section):
    """Fixed-wing UAV at constant altitude and airspeed with a bounded turn rate (Eq. 24)."""

    _path: typing.ClassVar[str] = "uav"
    speed: float = _f(20.0, "m/s", "constant airspeed V", lo=0.0, lo_open=True, hi=200.0)
    altitude: float = _f(100.0, "m", "constant altitude h above the ground plane",
                         lo=0.0, lo_open=True, hi=10000.0)
    max_turn_rate: float = _f(0.2, "rad/s", "turn-rate bound psi_dot_max",
                              lo=0.0, lo_open=True, hi=2.0)
    fov: float = _f(math.pi / 4, "rad", "full angle of the square camera field of view",
                    lo=0.0, lo_open=True, hi=math.pi, hi_open=True)


@dataclass(frozen=True)
class SensorParams(_Section):
    """The downward camera used as a bearing-only sensor (Eq. 26) or a range sensor (Eq. 19)."""

    _path: typing.ClassVar[str] = "sensor"
    kind: str = _f("bearing", "", "measurement model", choices=tuple(SENSOR_KINDS))
    p_miss: float = _f(0.1, "", "P(no detection | target in footprint)",
                       lo=0.0, hi=1.0, hi_open=True)
    sigma_bearing: float = _f(0.05, "rad", "bearing noise std (kind = bearing)",
                              lo=0.0, lo_open=True, hi=1.0)
    sigma_range: float = _f(5.0, "m", "range noise std (kind = range)",
                            lo=0.0, lo_open=True)

    @property
    def sigma(self) -> float:
        """Noise std of the selected measurement (rad for bearing, m for range)."""
        return self.sigma_bearing if self.kind == "bearing" else self.sigma_range


@dataclass(frozen=True)
class StreetParams(_Section):
    """One straight street of the map (``[[target.streets]]``, its centre line from
    (x0, y0) to (x1, y1)); streets are joined wherever they cross or touch."""

    _path: typing.ClassVar[str] = "target.streets"
    x0: float = _f(0.0, "m", "x of one end of the centre line")
    y0: float = _f(0.0, "m", "y of one end of the centre line")
    x1: float = _f(0.0, "m", "x of the other end")
    y1: float = _f(0.0, "m", "y of the other end")

    def _check(self) -> None:
        if math.hypot(self.x1 - self.x0, self.y1 - self.y0) <= 1e-6:
            raise ConfigError(f"target.streets.x1, y1 = ({self.x1!r}, {self.y1!r}) m: the "
                              f"street from ({self.x0!r}, {self.y0!r}) m has no length")


@dataclass(frozen=True)
class TargetParams(_Section):
    """Target motion model: the truth's, and the one the agents' filter assumes."""

    _path: typing.ClassVar[str] = "target"
    model: str = _f("random_walk", "", "the true motion: a Gaussian random walk, or a vehicle "
                    "driving on a street map (the [[target.streets]], or a grid of streets)",
                    choices=("random_walk", "streets"))
    filter_model: str = _f("truth", "", "the motion the agents' filter and planner assume: "
                           "the truth's (streets: the random walk confined to the streets), or "
                           "the free random walk whatever the truth", choices=("truth",
                                                                                "random_walk"))
    q: float = _f(10.0, "m^2", "random-walk variance per step per axis (the filter's, on "
                  "streets too)", lo=0.0)
    street_spacing: float = _f(200.0, "m", "streets: without [[target.streets]], streets run "
                               "east-west and north-south this far apart, the first half of "
                               "it in from the west and south edges", lo=0.0, lo_open=True)
    street_width: float = _f(10.0, "m", "streets: width of every street", lo=0.0,
                             lo_open=True)
    speed: float = _f(5.0, "m/s", "streets: the vehicle's mean speed", lo=0.0, hi=100.0)
    speed_std: float = _f(1.0, "m/s", "streets: std of its speed, drawn afresh each step",
                          lo=0.0)
    turn_straight: float = _f(0.5, "", "streets: at a crossing, P(straight on), renormalised "
                              "over the ways the crossing has", lo=0.0, hi=1.0)
    turn_left: float = _f(0.2, "", "streets: at a crossing, P(turn left)", lo=0.0, hi=1.0)
    turn_right: float = _f(0.2, "", "streets: at a crossing, P(turn right)", lo=0.0, hi=1.0)
    turn_back: float = _f(0.1, "", "streets: at a crossing, P(U-turn); at a dead end it "
                          "always turns back", lo=0.0, hi=1.0)
    stop_prob: float = _f(0.01, "", "streets: probability per step that a moving vehicle "
                          "stops", lo=0.0, hi=1.0)
    stop_time: float = _f(20.0, "s", "streets: mean duration of a stop", lo=0.0)
    streets: tuple[StreetParams, ...] = field(
        default=(), metadata={"doc": "streets: the street map ([[target.streets]], centre "
                              "lines); none: the grid of target.street_spacing"})
    start: str = _f("random", "", "initial position: drawn uniformly in the area, fixed, or "
                    "drawn from the agents' prior (cell by its probability, then uniformly in it)",
                    choices=("random", "fixed", "prior"))
    start_x: float = _f(500.0, "m", "initial x when start = fixed")
    start_y: float = _f(500.0, "m", "initial y when start = fixed")
    prior: str = _f("uniform", "", "the agents' initial belief: uniform over the area "
                    "(search), a Gaussian around the true start (tracking), a Gaussian around a "
                    "last known position (lkp), or three equal Gaussians around it (hypotheses)",
                    choices=("uniform", "gaussian", "lkp", "hypotheses"))
    prior_std: float = _f(30.0, "m", "std of each Gaussian of the initial belief", lo=0.0,
                          lo_open=True)
    prior_x: float = _f(500.0, "m", "x of the last known position (prior = lkp, hypotheses)")
    prior_y: float = _f(500.0, "m", "y of the last known position (prior = lkp, hypotheses)")
    prior_spread: float = _f(300.0, "m", "prior = hypotheses: distance of the three Gaussians' "
                             "centres from the last known position, at 90, 210 and 330 degrees",
                             lo=0.0)

    def _check(self) -> None:
        turns = (self.turn_straight, self.turn_left, self.turn_right, self.turn_back)
        if abs(sum(turns) - 1.0) > 1e-9:
            raise ConfigError(f"target.turn_straight + turn_left + turn_right + turn_back = "
                              f"{sum(turns)!r}: the four turn probabilities must sum to 1")
        if self.model != "streets" and self.streets:
            raise ConfigError(f"target.streets: {len(self.streets)} streets mean nothing with "
                              f"target.model = {self.model!r} (set target.model = 'streets')")


@dataclass(frozen=True)
class MemberParams(_Section):
    """One UAV of a team whose sensors or platforms differ (``[[team.members]]``, one table
    per UAV in index order). A field left out takes the scenario's ``[sensor]`` or ``[uav]``
    value; the turn-rate bound is the team's (``uav.max_turn_rate``)."""

    _path: typing.ClassVar[str] = "team.members"
    kind: str = _f("bearing", "", "measurement model of this UAV's sensor",
                   choices=tuple(SENSOR_KINDS))
    p_miss: float = _f(0.1, "", "P(no detection | target in footprint)",
                       lo=0.0, hi=1.0, hi_open=True)
    sigma: float = _f(0.05, "", "noise std: rad for a bearing, m for a range",
                      lo=0.0, lo_open=True)
    fov: float = _f(math.pi / 4, "rad", "full angle of the square camera field of view",
                    lo=0.0, lo_open=True, hi=math.pi, hi_open=True)
    altitude: float = _f(100.0, "m", "constant altitude h", lo=0.0, lo_open=True, hi=10000.0)
    speed: float = _f(20.0, "m/s", "constant airspeed V", lo=0.0, lo_open=True, hi=200.0)

    def _check(self) -> None:
        if self.kind == "bearing" and self.sigma > 1.0:
            raise ConfigError(f"team.members.sigma = {self.sigma!r}: a bearing's noise std "
                              f"[rad] must be in (0, 1]")


@dataclass(frozen=True)
class TeamParams(_Section):
    """The team: its size, formation at the start, and how its agents cooperate."""

    _path: typing.ClassVar[str] = "team"
    agents: int = _f(2, "", "number of UAVs M", lo=1, hi=128)
    strategy: str = _f("greedy", "", "cooperation strategy (world/catalogue.py)",
                       choices=strategy_names)
    coupling: str = _f("bound", "", "how an agent accounts for the others in its cost; left "
                       "out: the strategy's own ('individual' for those that plan alone)",
                       choices=COUPLINGS)
    start_y: float = _f(100.0, "m", "UAVs start this far north of the south edge, spread "
                        "evenly east-west", lo=0.0)
    start_heading: float = _f(math.pi / 2, "rad", "initial heading (pi/2 = north)",
                              lo=-math.pi, hi=math.pi)
    spacing: float = _f(0.0, "m", "east-west spacing of the UAVs at the start, centred on the "
                        "area; 0 spreads them evenly over its width", lo=0.0)
    formation: str = _f("line", "", "the start: line (along the south edge, team.start_y "
                        "north of it, team.spacing apart) or grid (one UAV at the centre of each "
                        "block of a near-square grid of blocks over the whole area, a large "
                        "team's start)", choices=("line", "grid"))
    members: tuple[MemberParams, ...] = field(
        default=(), metadata={"doc": "per-UAV sensor and platform ([[team.members]]); none: "
                              "every UAV has the [sensor] and [uav] of the scenario"})

    @classmethod
    def _complete(cls, data: Mapping[str, Any]) -> Mapping[str, Any]:
        """A ``[team]`` table without ``coupling`` gets its strategy's default."""
        strategy = data.get("strategy", cls.strategy)
        if "coupling" not in data and strategy in strategy_names():
            return {**data, "coupling": coupling_for(strategy, None)}
        return data

    def _check(self) -> None:
        try:
            coupling_for(self.strategy, self.coupling)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if self.members and len(self.members) != self.agents:
            raise ConfigError(f"team.members: {len(self.members)} [[team.members]] tables for "
                              f"team.agents = {self.agents}: give one per UAV, or none")
        if self.formation == "grid" and self.spacing > 0:
            raise ConfigError(f"team.spacing = {self.spacing!r} m means nothing with "
                              f"team.formation = 'grid' (the blocks set where each UAV starts): "
                              f"leave it out, or use team.formation = 'line'")


@dataclass(frozen=True)
class PlannerParams(_Section):
    """The receding-horizon expected-entropy planner (Eq. 3) and its computation budget."""

    _path: typing.ClassVar[str] = "planner"
    horizon: int = _f(3, "steps", "N: the plan holds N + 1 turn rates and its cost N + 1 "
                      "expected entropies", lo=0, hi=12)
    samples: int = _f(16, "", "sampled histories per sensor over the horizon, spread evenly "
                      "over its first-detection steps (at least one per step)", lo=1, hi=4096)
    prediction_samples: int = _f(16, "", "sampled histories per sensor behind the logged "
                                 "team-cost predictions (Fig. 6-8)", lo=1, hi=65536)
    budget: int = _f(32, "", "cost evaluations per plan decision (candidates + refinement)",
                     lo=1, hi=4096)
    coupling_extension: str = _f("per_step", "", "how per-step coupling bounds add up over "
                                 "the horizon", choices=("per_step", "cumulative"))
    seed_gain: float = _f(0.5, "1/s", "gain of the proportional heading seed toward the most "
                          "likely cell", lo=0.0)
    max_rounds: int = _f(4, "", "plan rounds per step in full cooperation", lo=1, hi=64)
    partitions: int = _f(4, "", "rsp strategy: the partitions n_d agents are drawn into each "
                         "step (the rounds a step takes)", lo=1, hi=128)
    change_tol: float = _f(1e-3, "rad/s", "full cooperation stops when no planned turn rate "
                           "moves more than this", lo=0.0)
    coordination_threshold: float = _f(
        1.0, "nats", "adaptive strategy: an agent sends its plans to a teammate only while the "
        "bound on their coupling over the horizon reaches this", lo=0.0)
    terminal: str = _f("reach", "", "the value beyond the horizon: reach (the probability "
                       "left where the UAV can sweep next, discounted by the time to get "
                       "there, less what teammates can reach sooner; 0 once the target is "
                       "tracked) or none (the paper's cost alone)",
                       choices=("none", "reach"))
    terminal_tau: float = _f(30.0, "s", "reach: time scale of the discount of what the UAV can "
                             "sweep after the horizon", lo=0.0, lo_open=True)
    terminal_entropy: float = _f(9.0, "nats", "reach: the entropy, at the horizon's end, of the "
                                 "belief about a tracked target; the reach is worth the entropy "
                                 "above it per unit of probability, so it fades once the target "
                                 "is found", lo=-100.0, hi=100.0)
    terminal_cell: float = _f(40.0, "m", "reach: side of the coarse cells it is computed on "
                              "(a whole number of grid cells)", lo=0.0, lo_open=True)
    outside_cost: float = _f(0.2, "nats", "reach: added to a plan's cost per step of the "
                             "horizon with the UAV's ground position outside the area, while "
                             "searching (the reach term on): among plans that see about as "
                             "much, stay over the area (studies/search.toml); 0 = none",
                             lo=0.0, hi=100.0)
    optimiser: str = _f("coordinate", "", "how a decision searches its controls: coordinate "
                        "(the candidate set, then coordinate refinement: the paper's) or mcts "
                        "(Monte-Carlo tree search over sequences of planner.mcts_levels turn "
                        "rates; team.strategy = dec_mcts always uses it)",
                        choices=("coordinate", "mcts"))
    mcts_levels: int = _f(5, "", "mcts: the turn rates of the action set, evenly spaced in "
                          "[-psi_dot_max, psi_dot_max]", lo=2, hi=15)
    mcts_hold: int = _f(1, "steps", "mcts: steps each action of the tree is held (1 lets the "
                        "tree be reused from step to step)", lo=1, hi=12)
    mcts_exploration: float = _f(0.5, "", "mcts: the UCT exploration constant c_uct (on costs "
                                 "normalised to [0, 1] within a search)", lo=0.0, hi=100.0)
    mcts_discount: float = _f(0.5, "", "mcts: the tree's statistics are scaled by this between "
                              "searches (a later round, the next step); 0 = a fresh tree each "
                              "search", lo=0.0, hi=1.0)
    mcts_batch: int = _f(8, "", "mcts: iterations evaluated together (one estimator call; "
                         "kept apart by a virtual loss)", lo=1, hi=256)
    mcts_wall: float = _f(0.0, "s", "mcts: wall-clock bound per search besides the budget, for "
                          "live runs (0 = none; with one, a run depends on the machine)",
                          lo=0.0, hi=60.0)
    dec_top_k: int = _f(3, "", "dec_mcts: the sequences of its tree each agent sends with "
                        "their probabilities", lo=1, hi=16)
    dec_beta: float = _f(0.05, "nats", "dec_mcts: the temperature of the distribution update "
                         "in round 0 (halved each round after)", lo=0.0, lo_open=True, hi=100.0)
    dec_alpha: float = _f(0.2, "", "dec_mcts: the step size of the distribution update",
                          lo=0.0, lo_open=True, hi=1.0)
    dec_updates: int = _f(10, "", "dec_mcts: distribution updates per round", lo=1, hi=1000)


@dataclass(frozen=True)
class CommsParams(_Section):
    """Limits of every agent-to-agent link, in simulated time (comms/links.py), and the
    transport. The world <-> agent channel is never limited."""

    _path: typing.ClassVar[str] = "comms"
    latency: float = _f(0.0, "s", "delay of every message", lo=0.0, hi=3600.0)
    jitter: float = _f(0.0, "s", "extra delay, uniform in [0, jitter]", lo=0.0, hi=3600.0)
    bandwidth: float = _f(0.0, "bytes/s", "capacity of each link, FIFO queued; 0 = unlimited",
                          lo=0.0)
    loss: float = _f(0.0, "", "probability that a message is lost", lo=0.0, hi=1.0,
                     hi_open=True)
    comm_range: float = _f(0.0, "m", "UAVs farther apart than this cannot hear each other; "
                           "0 = unlimited", lo=0.0)
    oosm_window: int = _f(10, "steps", "late likelihoods up to this many steps old are fused "
                          "by re-filtering; older ones are dropped", lo=0, hi=1000)
    relay: bool = _f(False, "", "with a comm_range: every agent forwards each teammate's "
                     "likelihood it gets, once, to the agents in its range, so that far "
                     "teammates' likelihoods arrive (late, over several hops; fused within "
                     "oosm_window)")
    transport: str = _f("zenoh", "", "how agents talk in `searchtrack run`",
                        choices=("zenoh", "memory"))
    control_deadline: float = _f(120.0, "s", "wall-clock wait for an agent's control; a "
                                 "missing control keeps the previous one", lo=0.0,
                                 lo_open=True)
    auth: str = _f("ed25519", "", "how messages are signed: each member with its own Ed25519 "
                   "key (nobody can sign as another; about 0.2 ms a message more), or one "
                   "HMAC key the whole run shares (faster)", choices=("ed25519", "hmac"))
    partition_wait: float = _f(60.0, "s", "wall-clock wait, once a member's liveliness "
                               "token is gone while its process may live on (another host, "
                               "a cut link), before it is declared down; a process found dead "
                               "on this host is declared down at once", lo=0.0, lo_open=True)

    def _check(self) -> None:
        if self.relay and self.comm_range <= 0:
            raise ConfigError(f"comms.relay = true with comms.comm_range = {self.comm_range!r}: "
                              f"relaying carries likelihoods past the communication range, and "
                              f"0 means every agent hears every other; set comms.comm_range > 0 "
                              f"[m], or leave comms.relay false")


@dataclass(frozen=True)
class RunParams(_Section):
    """Length of a run."""

    _path: typing.ClassVar[str] = "run"
    steps: int = _f(300, "", "simulated steps K (300: by then the default team has found the "
                    "target in 95 % of seeds, studies/run_length.toml)", lo=1, hi=1_000_000)
    stop_after_detection: int = _f(-1, "steps", "end the run this many steps after the first "
                                   "detection (searching studies); -1 runs all the steps",
                                   lo=-1, hi=1_000_000)
    predictions: bool = _f(True, "", "log every agent's team-cost predictions (Fig. 6-8) "
                           "each step; they cost planning time and draw from the agent's "
                           "random stream, so turning them off changes the run")


@dataclass(frozen=True)
class FaultParams(_Section):
    """A fault injected into the run, in simulated steps (docs/ARCHITECTURE.md, "Faults"):
    agent ``agent`` is killed at the start of step ``kill_at`` (over Zenoh the orchestrator
    kills its process with SIGKILL) and is back, restarted and resynchronised, at step
    ``kill_at + down``. Meanwhile its UAV flies the rest of its last plan, then a loiter turn,
    and the team plans without it. Separately, the link between agents ``cut_a`` and
    ``cut_b`` can be cut for ``cut_steps`` steps from ``cut_at``: both ways, every message
    sent meanwhile is lost (comms/links.py)."""

    _path: typing.ClassVar[str] = "faults"
    agent: int = _f(-1, "", "the agent killed; -1 = no fault", lo=-1, hi=127)
    kill_at: int = _f(1, "step", "the first step it misses", lo=1, hi=1_000_000)
    down: int = _f(10, "steps", "it is back this many steps later (beyond the run's end: "
                   "never)", lo=1, hi=1_000_000)
    cut_a: int = _f(-1, "", "one end of a cut agent-to-agent link; -1 = no cut", lo=-1,
                    hi=127)
    cut_b: int = _f(-1, "", "its other end", lo=-1, hi=127)
    cut_at: int = _f(1, "step", "the first step the link is cut (both ways: every message "
                     "sent from then is lost)", lo=0, hi=1_000_000)
    cut_steps: int = _f(10, "steps", "how long it stays cut", lo=1, hi=1_000_000)


@dataclass(frozen=True)
class Scenario:
    """Everything a run depends on besides code: a run is a function of its scenario."""

    seed: int = 0
    world: WorldParams = field(default_factory=WorldParams)
    grid: GridParams = field(default_factory=GridParams)
    uav: UAVParams = field(default_factory=UAVParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    target: TargetParams = field(default_factory=TargetParams)
    team: TeamParams = field(default_factory=TeamParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    comms: CommsParams = field(default_factory=CommsParams)
    run: RunParams = field(default_factory=RunParams)
    faults: FaultParams = field(default_factory=FaultParams)

    @classmethod
    def _complete(cls, data: Mapping[str, Any]) -> Mapping[str, Any]:
        """Each ``[[team.members]]`` table gets the ``[sensor]`` and ``[uav]`` values it
        leaves out (its noise: the sensor's std for the member's kind)."""
        team = data.get("team")
        if not isinstance(team, Mapping) or not team.get("members"):
            return data
        members = team["members"]
        if not isinstance(members, list | tuple):
            raise ConfigError(f"team.members = {members!r}: must be a list of tables "
                              f"([[team.members]])")
        sensor, uav = dict(data.get("sensor", {})), dict(data.get("uav", {}))
        sp, up = SensorParams(), UAVParams()
        filled = []
        for j, m in enumerate(members):
            if not isinstance(m, Mapping):
                raise ConfigError(f"team.members[{j}] = {m!r}: must be a table")
            kind = m.get("kind", sensor.get("kind", sp.kind))
            sigma_key = "sigma_bearing" if kind == "bearing" else "sigma_range"
            filled.append({"kind": kind,
                           "p_miss": sensor.get("p_miss", sp.p_miss),
                           "sigma": sensor.get(sigma_key, getattr(sp, sigma_key)),
                           "fov": uav.get("fov", up.fov),
                           "altitude": uav.get("altitude", up.altitude),
                           "speed": uav.get("speed", up.speed), **m})
        return {**data, "team": {**team, "members": filled}}

    def platform(self, agent: int) -> UAVParams:
        """UAV ``agent``'s platform: the ``[uav]`` values, with its member's speed, altitude
        and field of view in a team of differing members."""
        if not self.team.members:
            return self.uav
        m = self.team.members[agent]
        return dataclasses.replace(self.uav, speed=m.speed, altitude=m.altitude, fov=m.fov)

    def sensor_of(self, agent: int) -> MemberParams:
        """UAV ``agent``'s sensor and platform as one member (the ``[sensor]`` and ``[uav]``
        values when the team's members are all alike)."""
        if self.team.members:
            return self.team.members[agent]
        s, u = self.sensor, self.uav
        return MemberParams(kind=s.kind, p_miss=s.p_miss, sigma=s.sigma, fov=u.fov,
                            altitude=u.altitude, speed=u.speed)

    def _check_streets(self) -> None:
        """The street map lies in the area and has a street (target.model = 'streets')."""
        g, t = self.grid, self.target
        x1, y1 = g.x0 + g.width, g.y0 + g.height
        for j, st in enumerate(t.streets):
            for x, y in ((st.x0, st.y0), (st.x1, st.y1)):
                if not (g.x0 <= x <= x1 and g.y0 <= y <= y1):
                    raise ConfigError(f"target.streets[{j}]: the end ({x!r}, {y!r}) m lies "
                                      f"outside the area [{g.x0:g}, {x1:g}] x [{g.y0:g}, "
                                      f"{y1:g}]")
        if not t.streets and t.street_spacing / 2 >= min(g.width, g.height):
            raise ConfigError(f"target.street_spacing = {t.street_spacing!r} m: no street of "
                              f"the grid fits in the area ({g.width:g} m x {g.height:g} m); "
                              f"give a smaller spacing or [[target.streets]]")
        if t.street_width < g.cell / 4:
            raise ConfigError(f"target.street_width = {t.street_width!r} m: must be at least "
                              f"a quarter of grid.cell = {g.cell!r} m, or the filter's street "
                              f"cells miss the street")

    def __post_init__(self) -> None:
        _check_value("seed", self.seed, int, {"lo": 0, "hi": 2**63 - 1})
        # The footprint is bounded only if the tilted pyramid stays below the horizon:
        # max roll + fov/2 < pi/2 (Eq. 25 gives the roll at the maximum turn rate).
        if self.target.prior == "gaussian" and self.target.start != "fixed":
            raise ConfigError(f"target.prior = {self.target.prior!r} needs target.start = "
                              f"'fixed' (the Gaussian is centred on the known start), got "
                              f"target.start = {self.target.start!r}")
        g, t = self.grid, self.target
        if t.prior in ("lkp", "hypotheses") and not (
                g.x0 <= t.prior_x <= g.x0 + g.width and g.y0 <= t.prior_y <= g.y0 + g.height):
            raise ConfigError(f"target.prior_x, target.prior_y = ({t.prior_x!r}, {t.prior_y!r})"
                              f" m: the last known position must lie in the area "
                              f"[{g.x0:g}, {g.x0 + g.width:g}] x [{g.y0:g}, {g.y0 + g.height:g}]")
        if t.model == "streets":
            self._check_streets()
        if self.faults.agent >= self.team.agents:
            raise ConfigError(f"faults.agent = {self.faults.agent!r}: must be -1 (no fault) or "
                              f"an agent of the team, 0 .. {self.team.agents - 1}")
        f = self.faults
        if (f.cut_a >= 0) != (f.cut_b >= 0) or max(f.cut_a, f.cut_b) >= self.team.agents or (
                f.cut_a >= 0 and f.cut_a == f.cut_b):
            raise ConfigError(f"faults.cut_a, faults.cut_b = ({f.cut_a!r}, {f.cut_b!r}): must "
                              f"both be -1 (no cut) or two different agents of the team, "
                              f"0 .. {self.team.agents - 1}")
        for j in range(self.team.agents if self.team.members else 1):
            u = self.platform(j)
            where = f"team.members[{j}]" if self.team.members else "uav"
            max_roll = math.atan(u.speed * u.max_turn_rate / self.world.gravity)
            if max_roll + u.fov / 2 >= math.pi / 2 - 1e-6:
                raise ConfigError(
                    f"uav.max_turn_rate = {u.max_turn_rate!r} rad/s with {where}.speed = "
                    f"{u.speed!r} m/s gives a roll of {max_roll:.3f} rad, which with "
                    f"{where}.fov = {u.fov!r} rad tilts the camera above the horizon: "
                    f"need atan(V*u_max/g) + fov/2 < pi/2")


# --- TOML load / dump -------------------------------------------------------------------------

def _field_type(cls: type, name: str) -> Any:
    return _type_hints(cls)[name]


def _build(cls: type, data: Mapping[str, Any], path: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'scenario'} = {data!r}: must be a table")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = path or "the scenario"
        raise ConfigError(f"unknown field {(path + '.' if path else '') + unknown[0]!s} in "
                          f"{where}; allowed: {', '.join(sorted(names))}")
    complete = getattr(cls, "_complete", None)
    if complete is not None:
        data = complete(data)
    kwargs = {}
    for name, value in data.items():
        typ = _field_type(cls, name)
        sub = f"{path}.{name}" if path else name
        if isinstance(typ, type) and dataclasses.is_dataclass(typ):
            kwargs[name] = _build(typ, value, sub)
        elif typing.get_origin(typ) is tuple:
            item = typing.get_args(typ)[0]
            if not isinstance(value, list | tuple):
                raise ConfigError(f"{sub} = {value!r}: must be a list of tables ([[{sub}]])")
            kwargs[name] = tuple(_build_item(item, v, f"{sub}[{j}]", sub)
                                 for j, v in enumerate(value))
        else:
            kwargs[name] = value
    return cls(**kwargs)


def _build_item(cls: type, data: Any, path: str, generic: str) -> Any:
    """One table of a list of tables; its errors name it by index (``team.members[1]``)."""
    try:
        return _build(cls, data, path)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace(generic + ".", path + ".", 1)) from None


def scenario_from_dict(data: Mapping[str, Any]) -> Scenario:
    """Build and validate a :class:`Scenario` from nested mappings (missing keys = defaults)."""
    return _build(Scenario, data, "")


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """Nested plain dict of every field (the fully resolved scenario; lists of tables as
    lists of dicts)."""
    return dataclasses.asdict(scenario, dict_factory=lambda items: {
        k: list(v) if isinstance(v, tuple) else v for k, v in items})


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; ConfigError if it is missing or not TOML (``what``: its role)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} file {str(path)!r} is not valid TOML: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file; raise :class:`ConfigError` on any bad value."""
    return scenario_from_dict(read_toml(path, "scenario"))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as TOML, every field written with its unit and meaning as a comment.

    ``load_scenario`` of the output gives back an equal scenario (round trip).
    """
    lines: list[str] = []

    def emit(obj: Any, prefix: str) -> None:
        subs, lists = [], []
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                subs.append((f.name, value))
                continue
            if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
                lists.append((f.name, value))
                continue
            if isinstance(value, tuple) and not value and typing.get_origin(
                    _field_type(type(obj), f.name)) is tuple:
                value = []               # an empty list of tables
            meta = f.metadata
            note = ""
            if meta.get("doc"):
                unit = f" [{meta['unit']}]" if meta.get("unit") else ""
                note = f"  # {meta['doc']}{unit}"
            lines.append(f"{f.name} = {_toml_value(value)}{note}")
        for name, items in lists:
            table = f"{prefix}.{name}" if prefix else name
            for item in items:
                lines.append("")
                lines.append(f"[[{table}]]")
                emit(item, table)
        for name, value in subs:
            table = f"{prefix}.{name}" if prefix else name
            lines.append("")
            lines.append(f"[{table}]")
            emit(value, table)

    emit(scenario, "")
    return "\n".join(lines) + "\n"


def with_overrides(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """A copy of ``scenario`` with dotted-path overrides, e.g. ``{"sensor.p_miss": 0.2}``."""
    data = scenario_to_dict(scenario)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if part not in node or not isinstance(node[part], dict):
                raise ConfigError(f"unknown field {dotted!r}")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(f"unknown field {dotted!r}")
        node[parts[-1]] = value
    team = data["team"]
    if ("team.strategy" in overrides and "team.coupling" not in overrides
            and team["strategy"] in strategy_names()):
        try:
            coupling_for(team["strategy"], team["coupling"])
        except ValueError:
            del team["coupling"]   # another strategy: its own default coupling
    return scenario_from_dict(data)


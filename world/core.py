"""The world core: owns the truth (target and UAVs), in the spirit of PettingZoo's parallel API.

``reset(seed)`` returns each agent's start pose; ``step(controls)`` takes every agent's turn
rate u_k, sets the rolls (Eq. 25), computes the footprints at the current poses, samples each
sensor's observation z_k of the true target (Eq. 26), then advances the UAVs (Eq. 24) and the
target (a random walk, or a vehicle on streets) to step k + 1, and returns the observations.
The truth never leaves the core except through :meth:`truth`, for logging.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from comms.messages import Observation, SensorSpec
from world.footprint import view_footprints
from world.kinematics import step_pose
from world.scenario import Scenario
from world.sensors import Sensor, sensor_from_spec
from world.streets import street_mask, street_target
from world.target import RandomWalk, draw_from_prior, prior_belief

__all__ = ["RunSeeds", "WorldCore", "make_sensor", "sensor_spec", "start_poses", "start_sampler",
           "team_footprints", "team_speeds"]


class RunSeeds:
    """Named, independent random streams of one run, all spawned from the run's seed.

    ``target``: the target's start and walk; ``sensor(j)``: agent j's measurement noise in the
    world; ``agent(j)``: agent j's planner (its common random numbers).
    """

    def __init__(self, seed: int, n_agents: int) -> None:
        root = np.random.SeedSequence(seed)
        kids = root.spawn(1 + 2 * n_agents)
        self._target = kids[0]
        self._sensors = kids[1:1 + n_agents]
        self._agents = kids[1 + n_agents:]

    def target(self) -> np.random.Generator:
        """Generator of the target's start and motion."""
        return np.random.default_rng(self._target)

    def sensor(self, j: int) -> np.random.Generator:
        """Generator of agent j's observation noise (world side)."""
        return np.random.default_rng(self._sensors[j])

    def agent(self, j: int, restart: int = 0) -> np.random.Generator:
        """Generator of agent j's planner; ``restart`` k > 0: that of agent j restarted at
        step k after an outage (``[faults]``), a stream of its own (a restarted process
        cannot continue its predecessor's, and need not: the run stays a function of its
        scenario)."""
        if restart <= 0:
            return np.random.default_rng(self._agents[j])
        kid = self._agents[j]
        return np.random.default_rng(np.random.SeedSequence(
            kid.entropy, spawn_key=(*kid.spawn_key, 1 << 32, restart)))


def sensor_spec(scenario: Scenario, agent: int = 0) -> SensorSpec:
    """UAV ``agent``'s sensor description (:meth:`world.scenario.Scenario.sensor_of`: its
    ``[[team.members]]`` table, or the scenario's ``[sensor]`` and ``[uav]``)."""
    m = scenario.sensor_of(agent)
    return SensorSpec(kind=m.kind, p_miss=m.p_miss, sigma=m.sigma, altitude=m.altitude,
                      fov=m.fov)


def make_sensor(scenario: Scenario, agent: int = 0) -> Sensor:
    """UAV ``agent``'s measurement model (:func:`world.sensors.sensor_from_spec` of
    :func:`sensor_spec`)."""
    return sensor_from_spec(sensor_spec(scenario, agent))


def team_footprints(scenario: Scenario, poses: ArrayLike,
                    controls: ArrayLike) -> tuple[NDArray, NDArray]:
    """The roll (Eq. 25) and camera footprint of every UAV of the team: ``poses`` (..., M, 3)
    [m, m, rad] flying turn rates ``controls`` (..., M) [rad/s], each on its own platform
    (:meth:`world.scenario.Scenario.platform`). Returns roll (..., M) [rad] and corners
    (..., M, 4, 2) [m]."""
    g = scenario.world.gravity
    if not scenario.team.members:
        return view_footprints(poses, controls, scenario.uav, g)
    poses = np.asarray(poses, dtype=float)
    controls = np.broadcast_to(np.asarray(controls, dtype=float), poses.shape[:-1])
    parts = [view_footprints(poses[..., j, :], controls[..., j], scenario.platform(j), g)
             for j in range(poses.shape[-2])]
    return (np.stack([r for r, _ in parts], axis=-1),
            np.stack([c for _, c in parts], axis=-3))


def team_speeds(scenario: Scenario) -> float | NDArray:
    """Every UAV's airspeed [m/s]: one number for a team of equal platforms, else (M,)."""
    if not scenario.team.members:
        return scenario.uav.speed
    return np.array([m.speed for m in scenario.team.members])


def start_poses(scenario: Scenario) -> NDArray[np.float64]:
    """(M, 3) start poses [m, m, rad], all heading ``team.start_heading``.

    ``team.formation = "line"``: ``team.start_y`` north of the south edge, ``team.spacing``
    apart east-west around the centre, or spread evenly over the width when the spacing is 0.
    ``"grid"``: the area cut into c x r equal blocks, c = ceil(sqrt(M W / H)) columns and
    r = ceil(M / c) rows (near-square blocks), one UAV at the centre of each of the first M
    blocks, row by row from the south-west (the last row centred when it is not full).
    """
    g, team = scenario.grid, scenario.team
    m = team.agents
    if team.formation == "grid":
        cols = max(1, math.ceil(math.sqrt(m * g.width / g.height)))
        rows = math.ceil(m / cols)
        bw, bh = g.width / cols, g.height / rows
        idx = np.arange(m)
        row, col = idx // cols, (idx % cols).astype(float)
        last = m - (rows - 1) * cols               # UAVs in the last row
        col[row == rows - 1] += 0.5 * (cols - last)
        xs = g.x0 + bw * (col + 0.5)
        ys = g.y0 + bh * (row + 0.5)
        return np.stack([xs, ys, np.full(m, team.start_heading)], -1)
    if team.spacing > 0:
        xs = g.x0 + 0.5 * g.width + team.spacing * (np.arange(m) - 0.5 * (m - 1))
    else:
        xs = g.x0 + g.width * (np.arange(m) + 1) / (m + 1)
    return np.stack([xs, np.full(m, g.y0 + team.start_y), np.full(m, team.start_heading)], -1)


def start_sampler(scenario: Scenario, vehicle=None):
    """The draw of the target's start for a scenario's ``[target]``: a function of a
    generator returning the start (2,) [m] (the prior computed once, so that many starts are
    cheap):

    - ``fixed``: (start_x, start_y); ``prior``: from the agents' prior (a cell by its
      probability, then uniformly in it; on streets the prior cut to the street cells);
      ``random``: uniform in the area, or on streets uniform along the street map;
    - with a ``vehicle`` (:class:`world.streets.StreetTarget`, target.model = "streets")
      the vehicle is then put on the nearest street point, heading either way
      (:meth:`~world.streets.StreetTarget.reset`), and the start is its position; the
      function's ``vehicle=`` places another vehicle of the same map instead.
    """
    t, g = scenario.target, scenario.grid
    lo = np.array([g.x0, g.y0])
    hi = np.array([g.x0 + g.width, g.y0 + g.height])
    prior = None
    if t.start == "prior":
        xs = g.x0 + (np.arange(g.nx) + 0.5) * g.cell
        ys = g.y0 + (np.arange(g.ny) + 0.5) * g.cell
        prior = prior_belief(t, xs, ys)
        if vehicle is not None:          # the agents' prior is cut to the streets
            prior = prior * street_mask(scenario)

    default = vehicle

    def draw(rng: np.random.Generator, vehicle=default) -> NDArray[np.float64]:
        if t.start == "fixed":
            xy = np.array([t.start_x, t.start_y], dtype=float)
        elif prior is not None:
            xy = draw_from_prior(prior, g.x0, g.y0, g.cell, rng)
        elif vehicle is not None:        # uniformly along the streets
            edge, along = vehicle.network.sample(rng)
            xy = vehicle.network.point(edge, along)
        else:
            xy = lo + (hi - lo) * rng.random(2)
        if vehicle is not None:          # on the nearest street, heading either way
            xy = vehicle.reset(xy, rng)
        return xy

    return draw


class WorldCore:
    """Truth and sensing of one run."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n_agents = scenario.team.agents
        self.sensors = [make_sensor(scenario, j) for j in range(self.n_agents)]
        self.speeds = team_speeds(scenario)
        self.motion = RandomWalk(scenario.target.q)
        # a vehicle on the street map (target.model = "streets"), else the random walk
        self.vehicle = street_target(scenario) if scenario.target.model == "streets" else None
        self._start = start_sampler(scenario, self.vehicle)
        g = scenario.grid
        self.lo = np.array([g.x0, g.y0])
        self.hi = np.array([g.x0 + g.width, g.y0 + g.height])
        self.step_index = 0
        self.poses = start_poses(scenario)
        self.target = np.zeros(2)
        self._seeds: RunSeeds | None = None

    def reset(self, seed: int | None = None) -> dict[int, NDArray]:
        """Start a run; returns ``{agent: start pose (3,)}``."""
        seed = self.scenario.seed if seed is None else seed
        self._seeds = RunSeeds(seed, self.n_agents)
        self._target_rng = self._seeds.target()
        self._sensor_rngs = [self._seeds.sensor(j) for j in range(self.n_agents)]
        self.target = self._start(self._target_rng)
        self.poses = start_poses(self.scenario)
        self.step_index = 0
        return {j: self.poses[j].copy() for j in range(self.n_agents)}

    @property
    def seeds(self) -> RunSeeds:
        """The run's named random streams (after :meth:`reset`)."""
        if self._seeds is None:
            raise RuntimeError("reset() the world first")
        return self._seeds

    def step(self, controls: dict[int, float]) -> dict[int, Observation]:
        """Apply u_k for every agent, observe, advance to k + 1; returns the observations."""
        sc = self.scenario
        missing = [j for j in range(self.n_agents) if j not in controls]
        if missing:
            raise ValueError(f"no control for agents {missing} at step {self.step_index}")
        u = np.array([float(controls[j]) for j in range(self.n_agents)])
        if not np.all(np.isfinite(u)):
            raise ValueError(f"non-finite control at step {self.step_index}: {u}")
        u = np.clip(u, -sc.uav.max_turn_rate, sc.uav.max_turn_rate)
        roll, corners = team_footprints(sc, self.poses, u)
        obs = {}
        nxt = step_pose(self.poses, u, self.speeds, sc.world.dt, sc.uav.max_turn_rate)
        for j in range(self.n_agents):
            z = float(self.sensors[j].sample(self.poses[j], corners[j], self.target,
                                             self._sensor_rngs[j]))
            obs[j] = Observation(step=self.step_index, agent=j, pose=self.poses[j].copy(),
                                 roll=float(roll[j]), z=z, next_pose=nxt[j].copy())
        self.poses = nxt
        if self.vehicle is not None:
            self.target = self.vehicle.step(self._target_rng)
        else:
            self.target = self.motion.sample(self.target, self._target_rng, self.lo, self.hi)
        self.step_index += 1
        return obs

    def truth(self) -> dict:
        """The true state (for logs only): target (2,), poses (M, 3), step."""
        return {"step": self.step_index, "target": self.target.copy(),
                "poses": self.poses.copy()}



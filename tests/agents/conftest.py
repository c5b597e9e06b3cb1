"""Fixtures shared by the estimator, bound and kernel tests: the paper's UAV on a 200 m x 200 m
grid, Gaussian beliefs, and candidate views built the way RecedingHorizonPlanner.track builds
them (written out here so that the estimator is tested apart from the planner).

All of them are session-scoped: they are pure values and pure functions, so they are shared
safely, and Hypothesis ``@given`` tests may use them too.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from agents.filter import random_walk_kernel
from agents.grid import Grid
from agents.horizon import SensorTrack
from world.footprint import footprint_corners
from world.kinematics import roll_angle, rollout
from world.scenario import UAVParams, WorldParams


@pytest.fixture(scope="session")
def paper_uav() -> UAVParams:
    """The paper's UAV (the default UAVParams): speed, turn rate, altitude, field of view."""
    return UAVParams()


@pytest.fixture(scope="session")
def paper_world() -> WorldParams:
    """The default WorldParams: time step and gravity."""
    return WorldParams()


@pytest.fixture(scope="session")
def paper_grid() -> Grid:
    """A 40 x 40 grid of 5 m cells: 200 m x 200 m."""
    return Grid(nx=40, ny=40, cell=5.0)


@pytest.fixture(scope="session")
def paper_kernel(paper_grid: Grid) -> np.ndarray:
    """The random-walk prediction kernel on ``paper_grid`` with the paper's q = 10 m^2."""
    return random_walk_kernel(10.0, paper_grid.cell)


@pytest.fixture(scope="session")
def blob(paper_grid: Grid) -> Callable[..., np.ndarray]:
    """``blob(cx, cy, std, grid=paper_grid)``: a normalised Gaussian belief (ny, nx) centred
    at (cx, cy) [m] with standard deviation ``std`` [m] on ``grid``."""

    def blob(cx: float, cy: float, std: float, grid: Grid = paper_grid) -> np.ndarray:
        g = np.exp(-0.5 * ((grid.xs[None, :] - cx) ** 2 + (grid.ys[:, None] - cy) ** 2)
                   / std**2)
        return g / g.sum()

    return blob


@pytest.fixture(scope="session")
def make_track(paper_uav: UAVParams, paper_world: WorldParams) -> Callable[..., SensorTrack]:
    """``make_track(sensor, pose, controls)``: the views of candidate plans (C, T) from
    ``pose`` by ``paper_uav``, as RecedingHorizonPlanner.track builds them: observation t at
    the pose after u_0 .. u_{t-1}, with the roll of u_t."""
    uav, world = paper_uav, paper_world

    def make_track(sensor, pose, controls) -> SensorTrack:
        controls = np.atleast_2d(np.asarray(controls, dtype=float))
        n = controls.shape[0]
        start = np.broadcast_to(np.asarray(pose, dtype=float), (n, 1, 3))
        later = rollout(pose, controls[:, :-1], uav.speed, world.dt, uav.max_turn_rate)
        poses = np.concatenate([start, later], axis=1)
        roll = roll_angle(controls, uav.speed, world.gravity)
        corners = footprint_corners(poses, roll, uav.altitude, uav.fov)
        return SensorTrack(sensor, poses, corners)

    return make_track

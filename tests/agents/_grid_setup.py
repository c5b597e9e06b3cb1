"""Shared set-up of the estimator and bound tests: the paper's UAV on a 200 m x 200 m grid,
Gaussian beliefs, and candidate views built the way RecedingHorizonPlanner.track builds them
(written out here so that the estimator is tested apart from the planner)."""

from __future__ import annotations

import numpy as np

from agents.estimator import SensorTrack
from agents.filter import random_walk_kernel
from agents.grid import Grid
from world.footprint import footprint_corners
from world.kinematics import roll_angle, rollout
from world.scenario import UAVParams, WorldParams

UAV = UAVParams()
WORLD = WorldParams()
GRID = Grid(nx=40, ny=40, cell=5.0)          # 200 m x 200 m
KERNEL = random_walk_kernel(10.0, GRID.cell)  # the paper's q = 10 m^2


def blob(cx: float, cy: float, std: float, grid: Grid = GRID) -> np.ndarray:
    """A normalised Gaussian belief (ny, nx) centred at (cx, cy) [m]."""
    g = np.exp(-0.5 * ((grid.xs[None, :] - cx) ** 2 + (grid.ys[:, None] - cy) ** 2) / std**2)
    return g / g.sum()


def make_track(sensor, pose, controls) -> SensorTrack:
    """Views of candidate plans (C, T) from ``pose``, as RecedingHorizonPlanner.track builds
    them: observation t at the pose after u_0 .. u_{t-1}, with the roll of u_t."""
    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    n = controls.shape[0]
    start = np.broadcast_to(np.asarray(pose, dtype=float), (n, 1, 3))
    later = rollout(pose, controls[:, :-1], UAV.speed, WORLD.dt, UAV.max_turn_rate)
    poses = np.concatenate([start, later], axis=1)
    roll = roll_angle(controls, UAV.speed, WORLD.gravity)
    corners = footprint_corners(poses, roll, UAV.altitude, UAV.fov)
    return SensorTrack(sensor, poses, corners)

"""The rectangular grid of cells on which agents hold their belief.

Cells are indexed ``[iy, ix]`` (row = north, column = east), so a belief is an array of shape
``(ny, nx)``, or ``(batch, ny, nx)`` for a batch; flattened, cell ``iy * nx + ix``.
Cell centres are at ``x0 + (ix + 1/2) cell`` and ``y0 + (iy + 1/2) cell`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from world.footprint import inside_footprint
from world.scenario import GridParams

__all__ = ["Grid"]


@dataclass(frozen=True)
class Grid:
    """A grid of ``ny x nx`` square cells of side ``cell`` [m] with south-west corner (x0, y0)."""

    nx: int
    ny: int
    cell: float
    x0: float = 0.0
    y0: float = 0.0

    def __post_init__(self) -> None:
        if self.nx < 1 or self.ny < 1:
            raise ValueError(f"grid needs at least one cell per axis, got nx={self.nx}, "
                             f"ny={self.ny}")
        if not self.cell > 0:
            raise ValueError(f"grid cell must be > 0 m, got {self.cell!r}")

    @classmethod
    def from_params(cls, params: GridParams) -> Grid:
        """The grid described by a scenario's ``[grid]`` section."""
        return cls(nx=params.nx, ny=params.ny, cell=params.cell, x0=params.x0, y0=params.y0)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``."""
        return (self.ny, self.nx)

    @property
    def cell_area(self) -> float:
        """Area of one cell A [m^2]."""
        return self.cell * self.cell

    @property
    def lo(self) -> NDArray[np.float64]:
        """South-west corner of the area (2,) [m]."""
        return np.array([self.x0, self.y0])

    @property
    def hi(self) -> NDArray[np.float64]:
        """North-east corner of the area (2,) [m]."""
        return np.array([self.x0 + self.nx * self.cell, self.y0 + self.ny * self.cell])

    @cached_property
    def xs(self) -> NDArray[np.float64]:
        """Cell-centre x coordinates (nx,) [m]."""
        return self.x0 + (np.arange(self.nx) + 0.5) * self.cell

    @cached_property
    def ys(self) -> NDArray[np.float64]:
        """Cell-centre y coordinates (ny,) [m]."""
        return self.y0 + (np.arange(self.ny) + 0.5) * self.cell

    @cached_property
    def points(self) -> NDArray[np.float64]:
        """All cell centres, (ny * nx, 2) [m], in flattened (row-major) order."""
        gx, gy = np.meshgrid(self.xs, self.ys)
        return np.stack([gx.ravel(), gy.ravel()], axis=-1)

    def cell_of(self, xy: ArrayLike) -> NDArray[np.intp]:
        """Indices ``[iy, ix]`` of the cells holding positions (..., 2) [m], clipped to the grid."""
        xy = np.asarray(xy, dtype=float)
        ix = np.clip(np.floor((xy[..., 0] - self.x0) / self.cell), 0, self.nx - 1)
        iy = np.clip(np.floor((xy[..., 1] - self.y0) / self.cell), 0, self.ny - 1)
        return np.stack([iy, ix], axis=-1).astype(np.intp)

    def footprint_mask(self, corners: ArrayLike) -> NDArray[np.bool_]:
        """Cells whose centre lies in a footprint.

        corners : (..., 4, 2) [m]. Returns (..., ny, nx) bool. Only the rows and columns of
        the footprints' common bounding box are tested.
        """
        corners = np.asarray(corners, dtype=float)
        out = np.zeros(corners.shape[:-2] + self.shape, dtype=bool)
        ix0, ix1 = self._span(corners[..., 0], self.x0, self.nx)
        iy0, iy1 = self._span(corners[..., 1], self.y0, self.ny)
        if ix0 >= ix1 or iy0 >= iy1:
            return out
        c = corners[..., None, None, :, :]
        out[..., iy0:iy1, ix0:ix1] = inside_footprint(
            c, self.xs[None, ix0:ix1], self.ys[iy0:iy1, None])
        return out

    def _span(self, coords: NDArray, origin: float, n: int) -> tuple[int, int]:
        lo = int(np.floor((coords.min() - origin) / self.cell - 0.5))
        hi = int(np.ceil((coords.max() - origin) / self.cell - 0.5)) + 1
        return max(lo, 0), min(hi, n)

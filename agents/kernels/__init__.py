"""Compiled kernels (Numba) for the hot paths of the filter and the planner, by role.

Every kernel takes and returns plain NumPy arrays and numbers (or named tuples of them);
nothing here knows a scenario, a message or a class of the project, and nothing here
imports the rest of it. Each kernel has a NumPy reference that it is tested against
(``tests/agents/test_kernels.py``, ``tests/agents/test_terminal.py``):

- :mod:`~agents.kernels.numerics`: fdlibm ``_log``/``_exp``, ``_atan2``, the MXCSR
  flush-to-zero switch, the vectorising sum, angle wrapping, point-in-footprint, the
  measurement functions and the compile options every module uses;
- :mod:`~agents.kernels.filter`: the grid filter (Eq. 27-29) — ``predict``,
  ``predict_road``, ``entropy``, ``predict_update_entropy``, ``cell_likelihood_box`` and
  the box passes; references in :mod:`agents.filter`;
- :mod:`~agents.kernels.kinematics`: ``track`` (Eq. 24, 25) and ``nearest_max_cell``;
  references in :mod:`world`;
- :mod:`~agents.kernels.prior`: ``build_prior`` and ``max_box_sum``, the predicted prior;
- :mod:`~agents.kernels.estimator` (with :mod:`~agents.kernels.branches`):
  ``horizon_entropy`` (Eq. 3, 11, 14-15) and its argument records; the predicted prior's
  and the estimator's NumPy twin stays in :mod:`agents.estimator_numpy`, which is written
  in the estimator's own types (``PredictedPrior``, ``SensorTrack``, ``Draws``) and so sits
  above this package, not in it;
- :mod:`~agents.kernels.reach`: ``horizon_reach`` and ``reach_weights``, the value beyond
  the horizon;
- :mod:`~agents.kernels.bound`: ``horizon_bound`` and ``horizon_bound_range`` (Eq. 21-23);
  reference :func:`agents.bound.horizon_bound_numpy`;
- :mod:`~agents.kernels.compile`: ``as_input``, ``warm_up`` (the compilation groups under
  file locks) and the cache's source check.

``from agents import kernels`` gives every name below; the private helpers the tests check
directly (``_log``, ``_exp``, ``_atan2``, ``_predict_box``, ``_road_step``) are imported here
too (``import X as X``: re-exported), outside ``__all__``.
"""

from agents.kernels.bound import horizon_bound, horizon_bound_range
from agents.kernels.compile import as_input, clear_stale_caches, cold_groups, warm_up
from agents.kernels.estimator import DrawArrays, PriorArrays, SensorArrays, horizon_entropy
from agents.kernels.filter import _predict_box as _predict_box
from agents.kernels.filter import _road_step as _road_step
from agents.kernels.filter import (
    cell_likelihood_box,
    entropy,
    plogp_sum,
    predict,
    predict_road,
    predict_update_entropy,
)
from agents.kernels.kinematics import nearest_max_cell, track
from agents.kernels.numerics import _atan2 as _atan2
from agents.kernels.numerics import _exp as _exp
from agents.kernels.numerics import _log as _log
from agents.kernels.prior import build_prior, max_box_sum
from agents.kernels.reach import horizon_reach, reach_weights

__all__ = [
    "DrawArrays",
    "PriorArrays",
    "SensorArrays",
    "as_input",
    "build_prior",
    "cell_likelihood_box",
    "clear_stale_caches",
    "cold_groups",
    "entropy",
    "horizon_bound",
    "horizon_bound_range",
    "horizon_entropy",
    "horizon_reach",
    "max_box_sum",
    "nearest_max_cell",
    "plogp_sum",
    "predict",
    "predict_road",
    "predict_update_entropy",
    "reach_weights",
    "track",
    "warm_up",
]

clear_stale_caches()   # before any kernel is loaded from the cache (on its first call)

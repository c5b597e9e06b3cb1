"""How well a team searches: detection times, their curve against the classic anchors, time
spent outside the area, and redundancy, from a run's log.

A run's *detection time* is ``(k + 1) dt`` for the first step k at which any agent detected
the target (its observation is taken during step k), or none: a run of K steps that never
detects is *censored* at ``K dt``. All runs of a study are censored at the same time, so the
Kaplan-Meier estimate of ``P(detected by t)`` is the fraction of runs detected by t (t up to
the censoring time), with a Wilson interval, and the mean time to detection is reported as
the restricted mean ``E[min(T, K dt)] = integral of P(not detected by t) over [0, K dt]``.

Anchors, for M UAVs sweeping a footprint of width W at speed V over an area A
(``rate = M W V / A``, the fraction of the area an ideal sweep covers per second):
the ideal-coverage limit ``min(1, rate t)`` (every point seen once, no overlap, no turns;
a point stays in the footprint for several steps, so a pass's P_miss hardly matters) and
random search, Koopman's ``1 - exp(-rate t)``.

*Outside*: the fraction of UAV-steps, before the first detection, with the UAV's ground
position outside the area; *blind*: those whose footprint holds no cell centre of the area
(a UAV a few metres beyond the edge still sees a strip of it). *Redundancy*: of the ground
each UAV sweeps anew in its pass (its footprint at step k minus what its own footprints
covered in the last 10 s: a footprint 83 m long advancing 20 m a step, or swinging with the
roll, overlaps its own recent ones by construction), inside the area and before the first
detection, the fraction that a teammate had covered in the last 60 s (or covers at the same
step) or the UAV itself had covered 10 to 60 s before (circling back over its own track); on
the cells of the belief grid.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from world.core import team_footprints
from world.footprint import inside_footprint

__all__ = ["PASS_WINDOW", "REDUNDANCY_WINDOW", "anchors", "detection_curve",
           "detection_hazards", "footprints", "hazard_curve", "restricted_mean",
           "search_metrics", "vehicle_hazards", "wilson"]

REDUNDANCY_WINDOW = 60.0   # ground covered this recently is searched again [s]
PASS_WINDOW = 10.0         # a UAV's own footprints this recent are its current pass [s]


def sweep_rate(scenario) -> float:
    """``sum_j W_j V_j / A`` [1/s]: the fraction of the area an ideal sweep covers per second
    (``M W V / A`` for a team of equal platforms; W the footprint's level width)."""
    g = scenario.grid
    if not scenario.team.members:         # M W V / A as ever (the same bits as before)
        u = scenario.uav
        width = 2.0 * u.altitude * math.tan(0.5 * u.fov)
        return scenario.team.agents * width * u.speed / (g.width * g.height)
    swept = 0.0
    for j in range(scenario.team.agents):
        u = scenario.platform(j)
        swept += 2.0 * u.altitude * math.tan(0.5 * u.fov) * u.speed
    return swept / (g.width * g.height)


def anchors(rate: float, t: NDArray) -> dict[str, NDArray]:
    """The ideal-coverage limit and random search (Koopman) at times ``t`` [s]."""
    t = np.asarray(t, dtype=float)
    return {"ideal coverage": np.minimum(1.0, rate * t),
            "random search": 1.0 - np.exp(-rate * t)}


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (lower, upper) of a proportion k / n (95 % by default)."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def detection_curve(times: list[float | None], horizon: float,
                    t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """P(detected by t) at times ``t`` (<= the censoring time ``horizon``), with its Wilson
    interval, from detection times (None = censored at ``horizon``)."""
    n = len(times)
    det = np.array([x for x in times if x is not None], dtype=float)
    p, lo, hi = [], [], []
    for tt in np.asarray(t, dtype=float):
        k = int(np.sum(det <= tt + 1e-9))
        p.append(k / n if n else math.nan)
        a, b = wilson(k, n)
        lo.append(a)
        hi.append(b)
    return np.array(p), np.array(lo), np.array(hi)


def restricted_mean(times: list[float | None], horizon: float) -> list[float]:
    """``min(T, horizon)`` of each run [s] (its mean is the restricted mean detection time)."""
    return [min(x, horizon) if x is not None else horizon for x in times]


def footprints(scenario, lines: list[dict]) -> list[NDArray[np.float64]]:
    """Each logged step's footprints (M, 4, 2) [m]: the rolled camera's (Eq. 25) at the
    logged poses with the turn rates the world applied."""
    return [team_footprints(scenario, np.array(line["poses"], dtype=float),
                            np.array(line["controls"], dtype=float))[1]
            for line in lines]


def detection_hazards(scenario, lines: list[dict],
                      corners: list[NDArray] | None = None) -> NDArray[np.float64]:
    """The team's probability of detecting the target at each step given that it has not
    been detected before, for the footprints this run flew: ``h_k = 1 - Σ_x P(x_k | ∅_{0:k-1})
    Π_j P(∅ | x, s_k^j)`` (Eq. 27-29 with the null observation), on the agents' grid, from
    their prior and with their motion model. (K',): one value per logged step up to and
    including the first detection (the search steps).

    Before its first detection a team has only ever observed ∅, so the path it flies then
    is a function of its planners' random draws alone, not of where the target is; ``h_k``
    is the exact conditional probability of a first detection at step k given that path
    (the truth drawn from the same prior and moving by the same random walk, up to the
    grid's discretisation). A UAV whose agent is down (``[faults]``) sees nothing.
    Averaged over the runs still searching at step k it estimates
    the hazard of the detection time with far less variance than the 0/1 outcomes
    (:func:`hazard_curve`). Costs one prediction and M footprint boxes a step.
    ``corners``: :func:`footprints` of ``lines``, if already computed.
    """
    from agents.filter import GridFilter, cell_likelihood_box
    from agents.grid import Grid
    from world.core import make_sensor
    from world.target import RandomWalk, prior_belief

    if scenario.target.model == "streets":
        return vehicle_hazards(scenario, lines, corners)
    t = scenario.target
    grid = Grid.from_params(scenario.grid)
    filt = GridFilter(grid, RandomWalk(t.q), prior_belief(t, grid.xs, grid.ys))
    sensors = [make_sensor(scenario, j) for j in range(scenario.team.agents)]
    corners = footprints(scenario, lines) if corners is None else corners
    out = []
    for line, fp in zip(lines, corners, strict=True):
        poses = line["poses"]
        post = filt.belief.copy()
        down = set(line.get("down", ()))       # a down agent's observations are lost
        for j in range(len(poses)):
            if j in down:
                continue
            lik = cell_likelihood_box(sensors[j], math.nan, poses[j], fp[j], grid)
            post[lik.rows, lik.cols] *= lik.values
        z = float(post.sum())
        out.append(min(max(1.0 - z, 0.0), 1.0))     # (1 + 1e-16 with nothing in view)
        if any(a["detected"] for a in line["agents"]) or z <= 0.0:
            break
        filt.belief = post / z
        filt.predict()
    return np.array(out)


def vehicle_hazards(scenario, lines: list[dict], corners: list[NDArray] | None = None,
                    vehicles: int = 1000) -> NDArray[np.float64]:
    """:func:`detection_hazards` for a vehicle on streets (target.model = "streets"), whose
    motion no grid convolution describes: ``vehicles`` simulated vehicles of the truth's
    model, started each as the world starts the truth (:func:`world.core.start_sampler`),
    then driven as one fleet (:class:`world.streets.StreetFleet`), weighted by their
    probability of having gone unseen
    so far; ``h_k = Σ_i w_i P(seen_k | x_i) / Σ_i w_i``. A Monte-Carlo estimate of the same
    conditional probability (unbiased given the path; its spread shrinks as 1/sqrt(vehicles)
    and averages out over runs), from a generator of the run's seed, so a report is
    reproducible. (K',), as :func:`detection_hazards`. About 0.7 s per 100 steps with 1000
    vehicles (2-core development machine), most of it drawing the starts."""
    from world.core import start_sampler
    from world.streets import street_target

    rng = np.random.default_rng([scenario.seed, 0x4A2A])
    one = street_target(scenario)
    start = start_sampler(scenario, one)
    starts = []
    for _ in range(vehicles):                 # each start drawn as the world draws its truth
        start(rng)
        starts.append((one.edge, one.along, one.forward))
    fleet = one.fleet.spawn(vehicles)         # then driven as one vectorised fleet
    fleet.place(*zip(*starts, strict=True))
    p_det = np.array([1.0 - scenario.sensor_of(j).p_miss for j in range(scenario.team.agents)])
    corners = footprints(scenario, lines) if corners is None else corners
    w = np.ones(vehicles)
    out = []
    for line, fp in zip(lines, corners, strict=True):
        pos = fleet.xy                                                  # (n, 2)
        miss = np.ones(vehicles)
        down = set(line.get("down", ()))
        for j in range(len(line["poses"])):
            if j not in down:
                miss *= 1.0 - p_det[j] * inside_footprint(fp[j], pos[:, 0], pos[:, 1])
        total = w.sum()
        h = 1.0 - float((w * miss).sum() / total) if total > 0 else 0.0
        out.append(min(max(h, 0.0), 1.0))
        if any(a["detected"] for a in line["agents"]) or total <= 0.0:
            break
        w = w * miss
        w /= max(w.sum(), 1e-300)
        fleet.step(rng)
    return np.array(out)


def hazard_curve(hazards: list[NDArray], steps: int, weights: NDArray | None = None
                 ) -> NDArray[np.float64]:
    """P(not detected by the end of step k), k = 0 .. steps - 1, from the runs' per-step
    hazards (:func:`detection_hazards`; run i is searching at the steps its array covers):
    ``S_k = Π_{j<=k} (1 - λ_j)`` with ``λ_j`` the mean hazard of the runs still searching at
    step j, a Kaplan-Meier estimate whose event indicators are replaced by their conditional
    expectations given each run's path (so it needs no more than the same runs, and a run
    censored at ``steps`` contributes every step). ``weights`` (B, n): B weightings of the
    n runs at once (bootstrap counts), giving (B, steps). The restricted mean detection time
    is ``dt (1 + Σ_{k < steps-1} S_k)``."""
    n = len(hazards)
    h = np.zeros((n, steps))
    risk = np.zeros((n, steps))
    for i, hz in enumerate(hazards):
        k = min(len(hz), steps)
        h[i, :k] = hz[:k]
        risk[i, :k] = 1.0
    w = np.ones((1, n)) if weights is None else np.atleast_2d(np.asarray(weights, float))
    at_risk = w @ risk
    lam = np.divide(w @ h, at_risk, out=np.zeros_like(at_risk), where=at_risk > 0)
    surv = np.cumprod(1.0 - lam, axis=1)
    return surv[0] if weights is None else surv


def search_metrics(scenario, lines: list[dict], corners: list[NDArray] | None = None) -> dict:
    """The search figures of one run from its per-step log lines (module docstring):
    ``detect_time_s`` (None if never), ``search_s`` (the censoring time), ``search_steps``
    (the steps before the first detection, over which the next three are taken),
    ``outside_fraction``, ``blind_fraction``, ``redundancy`` and ``sweep_rate``.
    ``corners``: :func:`footprints` of ``lines``, if already computed."""
    g = scenario.grid
    dt = scenario.world.dt
    first = next((line["step"] for line in lines if any(a["detected"] for a in line["agents"])),
                 None)
    searching = [line for line in lines if first is None or line["step"] < first]
    xs = g.x0 + (np.arange(g.nx) + 0.5) * g.cell
    ys = g.y0 + (np.arange(g.ny) + 0.5) * g.cell
    m_agents = scenario.team.agents
    # per UAV, the last step each cell was in its footprint
    last = np.full((m_agents, g.ny, g.nx), -np.inf)
    window = REDUNDANCY_WINDOW / dt
    own = PASS_WINDOW / dt
    outside = blind = total = 0
    swept = redundant = 0
    corners = footprints(scenario, searching) if corners is None else corners
    for line, fp in zip(searching, corners, strict=False):   # searching: the log's first lines
        k = line["step"]
        poses = np.array(line["poses"], dtype=float)
        m = poses.shape[0]
        inside = ((poses[:, 0] >= g.x0) & (poses[:, 0] <= g.x0 + g.width)
                  & (poses[:, 1] >= g.y0) & (poses[:, 1] <= g.y0 + g.height))
        down = set(line.get("down", ()))
        up = [j for j in range(m) if j not in down]                        # searching UAVs
        outside += int(np.sum(~inside[up]))
        total += len(up)
        masks = [_cells(fp[j], xs, ys, g) if j in up else np.zeros((g.ny, g.nx), bool)
                 for j in range(m)]
        blind += sum(not masks[j].any() for j in up)
        # per cell, how many UAVs see it now or saw it lately: a teammate of j did where the
        # count exceeds j's own part of it (M grids a step, not M^2)
        recent = [masks[i] | (last[i] >= k - window) for i in range(m)]
        count = np.sum(recent, axis=0, dtype=np.int32)
        for j in up:
            new = masks[j] & ~(last[j] >= k - own)          # beyond its own current pass
            seen = (last[j] >= k - window) | (count > recent[j])   # itself 10 to 60 s ago,
            swept += int(new.sum())                                 # or a teammate
            redundant += int((new & seen).sum())
        for j in range(m):
            last[j][masks[j]] = k
    return {"detect_time_s": None if first is None else (first + 1) * dt,
            "search_s": len(lines) * dt, "search_steps": len(searching),
            "outside_fraction": outside / total if total else math.nan,
            "blind_fraction": blind / total if total else math.nan,
            "redundancy": redundant / swept if swept else math.nan,
            "sweep_rate": sweep_rate(scenario)}


def _cells(corners: NDArray, xs: NDArray, ys: NDArray, g) -> NDArray[np.bool_]:
    """Cells (ny, nx) whose centre lies in a footprint (4, 2)."""
    out = np.zeros((ys.size, xs.size), dtype=bool)
    ix0 = max(int(np.floor((corners[:, 0].min() - g.x0) / g.cell)), 0)
    ix1 = min(int(np.ceil((corners[:, 0].max() - g.x0) / g.cell)) + 1, xs.size)
    iy0 = max(int(np.floor((corners[:, 1].min() - g.y0) / g.cell)), 0)
    iy1 = min(int(np.ceil((corners[:, 1].max() - g.y0) / g.cell)) + 1, ys.size)
    if ix0 < ix1 and iy0 < iy1:
        out[iy0:iy1, ix0:ix1] = inside_footprint(corners, xs[None, ix0:ix1],
                                                 ys[iy0:iy1, None])
    return out

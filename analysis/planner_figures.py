"""The paper's planner results: Fig. 1 (horizon), Fig. 3 (symmetric optima), Fig. 6-8
(predicted against realised cost) and the prediction-accuracy table.

Fig. 6-8 protocol: two UAVs share (fuse) every observation, plan with horizon N = 3 (greedy
order, coupling by the bound), and at every step each agent records the team cost it
predicts for the final plans in three ways (``individual``: C + sum_j J_j, no coupling;
``bound``: plus the pairwise most informative bound; ``joint``: all sensors simulated). The
*realised* cost of the prediction made at step k is ``sum_{i=k}^{k+N} H(P(x_i | z_{1:i}))``,
the entropies the fused belief actually had. Errors are pooled over steps and seeds:
``mse = mean (predicted - realised)^2`` [nats^2], ``rms_pct = 100 sqrt(mse) / mean realised``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analysis.launch.run import run_team
from world.scenario import Scenario, with_overrides

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["PAPER", "fig1", "fig1_figure", "fig3", "fig3_figure", "fig678", "fig678_figure",
           "prediction_accuracy", "write_planner_figures"]

PAPER = {"individual": {"mse": 6.99, "rms_pct": 11.0}, "bound": {"mse": 5.44, "rms_pct": 9.7},
         "per_sensor": {"individual": [4.99, 8.99], "bound": [6.08, 4.79]}}
MODES = ("individual", "bound", "joint")


def _figure(**kwargs) -> Figure:
    """A figure built without pyplot: no backend is touched, nothing is registered."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def tracking_scenario(**overrides) -> Scenario:
    """A slowly moving target already detected (Gaussian prior), UAVs a short way south."""
    base = {"target.start": "fixed", "target.start_x": 500.0, "target.start_y": 500.0,
            "target.prior": "gaussian", "target.prior_std": 20.0, "team.start_y": 380.0,
            "team.spacing": 120.0}
    base.update(overrides)
    return with_overrides(Scenario(), base)


# --- Fig. 1 --------------------------------------------------------------------------------

def fig1(out: Path, steps: int = 60, seed: int = 1) -> dict:
    """One UAV tracking a slowly moving target with horizon N = 1 and N = 4: runs them,
    writes ``fig1_horizon.png`` (:func:`fig1_figure`) and returns their summaries."""
    runs = {}
    result = {}
    for n in (1, 4):
        sc = tracking_scenario(**{"team.agents": 1, "planner.horizon": n, "run.steps": steps,
                                  "seed": seed, "team.strategy": "independent",
                                  "team.coupling": "individual"})
        recs: list = []
        summary = run_team(sc, None, progress=recs.append, predictions=False)
        runs[n] = (recs, summary)
        result[f"N{n}"] = {k: summary[k] for k in ("mean_entropy", "rmse", "detections")}
    fig1_figure(runs).savefig(out / "fig1_horizon.png")
    return result


def fig1_figure(runs: dict[int, tuple[list[dict], dict]]) -> Figure:
    """Fig. 1 from :func:`fig1`'s runs, ``{horizon N: (step records, run summary)}``: one
    panel per horizon."""
    fig = _figure(figsize=(10, 5), dpi=110)
    axes = fig.subplots(1, len(runs), sharex=True, sharey=True, squeeze=False)[0]
    for ax, (n, (recs, summary)) in zip(axes, runs.items(), strict=True):
        poses = np.array([r["poses"][0] for r in recs])
        target = np.array([r["target"] for r in recs])
        ax.plot(poses[:, 0], poses[:, 1], "C0-", lw=1.2, label="UAV")
        ax.plot(poses[0, 0], poses[0, 1], "C0o")
        ax.plot(target[:, 0], target[:, 1], "k-", lw=2, label="target")
        ax.set_title(f"N = {n}: mean entropy {summary['mean_entropy']:.2f} nats, "
                     f"rms error {summary['rmse']:.1f} m", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x east [m]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y north [m]")
    axes[0].legend(fontsize=8)
    fig.suptitle("Fig. 1: one UAV, slowly moving target, horizon N = "
                 + " vs N = ".join(str(n) for n in runs), fontsize=10)
    fig.tight_layout()
    return fig


# --- Fig. 3 --------------------------------------------------------------------------------

def fig3_setup(horizon: int = 4):
    """One UAV heading east on the grid's centre line, a stationary target 90 m ahead, known
    to ~20 m: (planner, belief, pose, target)."""
    from agents.filter import random_walk_kernel
    from agents.planner import RecedingHorizonPlanner

    sc = with_overrides(Scenario(), {"grid.width": 500.0, "grid.height": 500.0,
                                     "target.q": 0.0, "planner.horizon": horizon,
                                     "planner.budget": 60, "planner.samples": 240})
    planner = RecedingHorizonPlanner.from_scenario(sc, kernel=random_walk_kernel(0.0, sc.grid.cell))
    grid = planner.grid
    gx, gy = np.meshgrid(grid.xs, grid.ys)
    target = np.array([240.0, 250.0])
    belief = np.exp(-0.5 * ((gx - target[0]) ** 2 + (gy - target[1]) ** 2) / 20.0**2)
    belief /= belief.sum()
    pose = np.array([150.0, 250.0, 0.0])
    return planner, belief, pose, target


def fig3(out: Path, seed: int = 3) -> dict:
    """The two symmetric locally optimal plans around a stationary target, and the cost of
    constant-turn plans showing the locally worst straight path between them: writes
    ``fig3_local_optima.png`` (:func:`fig3_figure`), returns the plans and costs."""
    planner, belief, pose, target = fig3_setup()
    umax = planner.uav.max_turn_rate
    t_steps = planner.steps
    res = {}
    for name, sgn in (("left", 1.0), ("right", -1.0)):
        d = planner.plan(belief, pose, 0, "individual", [], np.random.default_rng(seed),
                         start=np.full((1, t_steps), sgn * 0.1 * umax))
        res[name] = d
    # the objective the decisions minimise, on their own common random numbers
    ctx = planner.begin(belief, pose, np.random.default_rng(seed))
    rates = np.linspace(-umax, umax, 41)
    family = np.repeat(rates[:, None], t_steps, axis=1)
    costs = planner.objective(ctx, "individual")(ctx, family)
    fig3_figure(planner, pose, target, res, rates, costs).savefig(out / "fig3_local_optima.png")
    return {name: {"controls": d.controls.tolist(), "cost": d.objective}
            for name, d in res.items()} | {"straight_cost": float(costs[len(rates) // 2])}


def fig3_figure(planner, pose: np.ndarray, target: np.ndarray, plans: dict, rates: np.ndarray,
                costs: np.ndarray) -> Figure:
    """Fig. 3 from :func:`fig3`'s computation: the straight plan and the ``plans["left"]``
    and ``plans["right"]`` optima (decisions) flown from ``pose``, and the cost of the
    constant-turn plans ``rates`` [rad/s] (``costs`` [nats])."""
    t_steps = planner.steps
    fig = _figure(figsize=(11, 4.6), dpi=110)
    ax, ax2 = fig.subplots(1, 2)
    straight = planner.track(pose, np.zeros((1, t_steps)))
    for label, track, color in (("straight", straight, "0.5"),
                                ("left optimum", planner.track(pose, plans["left"].controls[None]),
                                 "C0"),
                                ("right optimum",
                                 planner.track(pose, plans["right"].controls[None]), "C1")):
        p = np.concatenate([pose[None], track.poses[0]])
        ax.plot(p[:, 0], p[:, 1], "-o", color=color, ms=3, label=label)
        for c in track.corners[0]:
            ax.fill(c[:, 0], c[:, 1], color=color, alpha=0.08)
    ax.plot(*target, "k*", ms=12, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.legend(fontsize=8)
    ax.set_title(f"Fig. 3: locally optimal plans, N = {t_steps - 1}", fontsize=9)
    ax2.plot(rates, costs, "k-")
    for name, color in (("left", "C0"), ("right", "C1")):
        ax2.axhline(plans[name].objective, color=color, ls="--",
                    label=f"{name} optimum {plans[name].objective:.2f} nats")
    ax2.set_xlabel("constant turn rate of the plan [rad/s] (positive = left)")
    ax2.set_ylabel("expected entropy over the horizon J [nats]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --- Fig. 6-8 and the accuracy table -------------------------------------------------------

def realised_costs(records: list[dict], horizon: int) -> np.ndarray:
    """(K - N, M) realised cost of each step's prediction: sum of the next N + 1 entropies."""
    ent = np.array([[a["entropy"] for a in r["agents"]] for r in records])
    k = ent.shape[0] - horizon
    return np.array([ent[i:i + horizon + 1].sum(axis=0) for i in range(max(k, 0))])


def predicted_costs(records: list[dict], horizon: int) -> dict[str, np.ndarray]:
    """(K - N, M) predicted costs per mode."""
    k = len(records) - horizon
    return {m: np.array([[a["predicted"][m] for a in r["agents"]] for r in records[:k]])
            for m in MODES}


def prediction_accuracy(runs: list[list[dict]], horizon: int) -> dict:
    """MSE [nats^2] and rms error [% of the mean realised cost], per sensor and averaged."""
    real = np.concatenate([realised_costs(r, horizon) for r in runs])
    preds = [predicted_costs(r, horizon) for r in runs]
    out: dict = {"seeds": len(runs), "horizon": horizon, "predictions": int(real.shape[0]),
                 "mean_realised": float(real.mean())}
    for m in MODES:
        p = np.concatenate([pr[m] for pr in preds])
        err2 = (p - real) ** 2
        per = [{"mse": float(err2[:, j].mean()),
                "rms_pct": float(100 * np.sqrt(err2[:, j].mean()) / real[:, j].mean()),
                "bias": float((p - real)[:, j].mean())} for j in range(real.shape[1])]
        out[m] = {"mse": float(err2.mean()),
                  "rms_pct": float(100 * np.sqrt(err2.mean()) / real.mean()),
                  "bias": float((p - real).mean()), "per_sensor": per}
    out["paper"] = PAPER
    return out


def fig678(out: Path, seeds: int = 10, steps: int = 40, first_seed: int = 0,
           progress=None) -> dict:
    """Run the two-UAV tracking runs, draw Fig. 6-8 for the first seed
    (``fig678_prediction.png``, :func:`fig678_figure`), write the table
    (``prediction_accuracy.json``) and return it."""
    runs = []
    horizon = 3
    for s in range(first_seed, first_seed + seeds):
        sc = tracking_scenario(**{"team.agents": 2, "planner.horizon": horizon,
                                  "run.steps": steps, "seed": s, "team.strategy": "greedy",
                                  "team.coupling": "bound", "planner.prediction_samples": 64})
        recs: list = []
        run_team(sc, None, progress=recs.append)
        runs.append(recs)
        if progress is not None:
            progress(s)
    acc = prediction_accuracy(runs, horizon)
    (out / "prediction_accuracy.json").write_text(json.dumps(acc, indent=2) + "\n")
    fig678_figure(runs[0], acc).savefig(out / "fig678_prediction.png")
    return acc


def fig678_figure(recs: list[dict], acc: dict) -> Figure:
    """Fig. 6-8 from one two-UAV run's step records and :func:`prediction_accuracy`'s table
    (its horizon; the rms errors in the legends)."""
    horizon = acc["horizon"]
    real = realised_costs(recs, horizon)
    pred = predicted_costs(recs, horizon)
    fig = _figure(figsize=(15, 4.6), dpi=110)
    axes = fig.subplots(1, 3)
    poses = np.array([r["poses"] for r in recs])
    target = np.array([r["target"] for r in recs])
    ax = axes[0]
    for j in range(poses.shape[1]):
        ax.plot(poses[:, j, 0], poses[:, j, 1], lw=1.2, label=f"UAV {j + 1}")
    ax.plot(target[:, 0], target[:, 1], "k-", lw=2, label="target")
    ax.set_aspect("equal")
    ax.set_title("Fig. 6: two UAVs, N = 3, shared estimate", fontsize=9)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.legend(fontsize=8)
    steps_axis = np.arange(real.shape[0])
    for j, ax in enumerate(axes[1:]):
        ax.plot(steps_axis, real[:, j], "k-", lw=2, label="realised")
        for m, style in zip(MODES, ("C1:", "C0--", "C2-"), strict=True):
            ax.plot(steps_axis, pred[m][:, j], style, lw=1.3,
                    label=f"predicted, {m} (rms {acc[m]['per_sensor'][j]['rms_pct']:.1f} %)")
        ax.set_title(f"Fig. {7 + j}: cost predicted by sensor {j + 1} vs realised", fontsize=9)
        ax.set_xlabel("step k [s]")
        ax.set_ylabel("cost over the horizon [nats]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def format_accuracy(acc: dict) -> str:
    """The accuracy table beside the paper's figures."""
    lines = [f"prediction accuracy over {acc['seeds']} seeds, {acc['predictions']} predictions "
             f"per sensor (N = {acc['horizon']}; mean realised cost "
             f"{acc['mean_realised']:.1f} nats)",
             f"{'mode':>11} {'MSE':>7} {'rms %':>7} {'bias':>7} {'MSE s1':>7} {'MSE s2':>7}"
             f" {'paper MSE':>10} {'paper rms %':>12}"]
    for m in MODES:
        a = acc[m]
        paper = PAPER.get(m, {})
        lines.append(f"{m:>11} {a['mse']:7.2f} {a['rms_pct']:7.1f} {a['bias']:7.2f} "
                     f"{a['per_sensor'][0]['mse']:7.2f} "
                     f"{a['per_sensor'][-1]['mse']:7.2f} "
                     f"{paper.get('mse', float('nan')):10.2f} "
                     f"{paper.get('rms_pct', float('nan')):12.1f}")
    return "\n".join(lines)


def write_planner_figures(out: str | Path, seeds: int = 10, steps: int = 40,
                          progress=None) -> dict:
    """All planner figures and ``prediction_accuracy.json`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"fig1": fig1(out), "fig3": fig3(out)}
    res["accuracy"] = fig678(out, seeds=seeds, steps=steps, progress=progress)
    return res

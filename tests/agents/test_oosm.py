"""Tests of out-of-sequence fusion (agents/core.py, AgentCore.finish_step): likelihoods that
arrive late, within comms.oosm_window steps, are re-filtered into the belief exactly as if
they had come on time; older ones are dropped and counted."""

from __future__ import annotations

import numpy as np
import pytest
from small_scenarios import small_scenario

from analysis.launch.run import build_agent
from comms.messages import Likelihood
from world.core import WorldCore
from world.scenario import Scenario

STEPS = 10


def _scenario(**kw) -> Scenario:
    """The small scenario with three agents: two teammates whose likelihoods come late."""
    return small_scenario({"team.agents": 3, **kw})


def _world_observations(sc: Scenario, steps: int, seed: int = 0) -> list[dict]:
    """Observations of every agent for ``steps`` steps under fixed random controls."""
    world = WorldCore(sc)
    world.reset(sc.seed)
    rng = np.random.default_rng(seed)
    m = sc.team.agents
    return [world.step({j: float(rng.uniform(-0.2, 0.2)) for j in range(m)})
            for _ in range(steps)]


def _liks(obs: list[dict], sc: Scenario, me: int = 0) -> dict[tuple[int, int], Likelihood]:
    """The teammates' likelihood messages, keyed (step, agent)."""
    core = build_agent(sc, 1, predictions=False)
    return {(k, j): Likelihood(step=k, agent=j, pose=o[j].pose, roll=o[j].roll, z=o[j].z,
                               sensor=core.spec)
            for k, o in enumerate(obs) for j in o if j != me}


def _drive(sc: Scenario, obs: list[dict], schedule: dict[int, list[Likelihood]], me: int = 0):
    """Run agent ``me``'s core through the steps, handing it at step k the teammates'
    likelihoods scheduled for k; returns the core, its records and its belief after each
    step."""
    core = build_agent(sc, me, predictions=False)
    records, beliefs = [], []
    for k, o in enumerate(obs):
        core.begin_step(k, o[me].pose)
        for msg in schedule.get(k, []):
            core.receive(msg)
        core.observe(o[me])
        records.append(core.finish_step(k))
        beliefs.append(core.filter.belief.copy())
    return core, records, beliefs


def _schedule(liks: dict, delay, last: int) -> dict[int, list[Likelihood]]:
    """Deliver each likelihood (step k) at step min(k + delay(k, j), last)."""
    out: dict[int, list] = {}
    for (k, j), msg in liks.items():
        out.setdefault(min(k + delay(k, j), last), []).append(msg)
    return out


def _random_delays(seed: int, hi: int):
    rng = np.random.default_rng(seed)
    table = rng.integers(0, hi + 1, (STEPS, 8))
    return lambda k, j: int(table[k, j])


DELAYS = {
    "one-step": lambda k, j: 1,
    "two-steps": lambda k, j: 2,          # comms.latency 2.2 s at dt = 1 s
    "per-agent": lambda k, j: j + 1,
    "random-0-4": _random_delays(3, 4),
    "all-at-the-end": lambda k, j: STEPS,
}


@pytest.mark.parametrize("name", list(DELAYS), ids=list(DELAYS))
def test_late_likelihoods_give_the_on_time_belief(name):
    """Once every likelihood is in, a core that got them late (within the window) holds the
    same belief, to 1e-12, as one that got each on time; the late ones are counted."""
    sc = _scenario()
    obs = _world_observations(sc, STEPS)
    liks = _liks(obs, sc)
    on_time, rec_ref, bel_ref = _drive(sc, obs, _schedule(liks, lambda k, j: 0, STEPS - 1))
    sched = _schedule(liks, DELAYS[name], STEPS - 1)
    late, rec_late, bel_late = _drive(sc, obs, sched)
    np.testing.assert_allclose(late.filter.belief, on_time.filter.belief, rtol=0, atol=1e-12)
    assert rec_late[-1]["entropy"] == pytest.approx(rec_ref[-1]["entropy"], abs=1e-9)
    n_late = sum(len([m for m in msgs if m.step < k]) for k, msgs in sched.items())
    assert n_late > 0
    assert late.late_fused == n_late and rec_late[-1]["late_fused"] == n_late
    assert late.too_old == 0 and on_time.late_fused == 0
    # the test is not vacuous: on the way, the late core's belief did differ
    assert any(np.abs(a - b).max() > 1e-6 for a, b in zip(bel_late, bel_ref, strict=True))


def test_on_time_fused_list_names_the_agents():
    """The step record's 'fused' lists the agents whose likelihood of that step was fused on
    time: all of them on time, only the agent itself when the teammates' are late."""
    sc = _scenario()
    obs = _world_observations(sc, 4)
    liks = _liks(obs, sc)
    _, rec_ref, _ = _drive(sc, obs, _schedule(liks, lambda k, j: 0, 3))
    _, rec_late, _ = _drive(sc, obs, _schedule(liks, lambda k, j: 1, 3))
    assert all(r["fused"] == [0, 1, 2] for r in rec_ref)
    # delays of one step, the last step's likelihoods on time (the schedule ends there)
    assert [r["fused"] for r in rec_late] == [[0], [0], [0], [0, 1, 2]]
    assert [r["late_fused"] for r in rec_late] == [0, 2, 4, 6]


@pytest.mark.parametrize(("window", "age", "dropped"),
                         [(3, 3, False), (3, 4, True), (1, 1, False), (1, 2, True),
                          (0, 1, True), (10, 9, False)],
                         ids=["w3-age3-kept", "w3-age4-dropped", "w1-age1-kept",
                              "w1-age2-dropped", "w0-age1-dropped", "w10-age9-kept"])
def test_likelihood_older_than_the_window_is_dropped_and_counted(window, age, dropped):
    """A likelihood up to oosm_window steps old is re-filtered; an older one is dropped,
    counted in too_old, and leaves the belief of a core that never received it."""
    sc = _scenario(**{"comms.oosm_window": window})
    steps = age + 3
    obs = _world_observations(sc, steps, seed=1)
    liks = _liks(obs, sc)
    target = liks[(1, 1)]                       # agent 1's likelihood of step 1
    rest = {key: v for key, v in liks.items() if key != (1, 1)}
    base = _schedule(rest, lambda k, j: 0, steps - 1)
    with_late = {k: list(v) for k, v in base.items()}
    with_late.setdefault(1 + age, []).append(target)
    core, recs, _ = _drive(sc, obs, with_late)
    never, _, _ = _drive(sc, obs, base)
    on_time, _, _ = _drive(sc, obs, _schedule(liks, lambda k, j: 0, steps - 1))
    if dropped:
        assert core.too_old == 1 and recs[-1]["too_old"] == 1
        assert core.late_fused == 0
        np.testing.assert_allclose(core.filter.belief, never.filter.belief, rtol=0, atol=1e-12)
    else:
        assert core.too_old == 0 and core.late_fused == 1
        np.testing.assert_allclose(core.filter.belief, on_time.filter.belief, rtol=0,
                                   atol=1e-12)


def test_likelihood_for_a_future_step_is_held_until_that_step():
    """A likelihood of a later step received early is kept and fused on time at its step."""
    sc = _scenario()
    obs = _world_observations(sc, 4)
    liks = _liks(obs, sc)
    early = _schedule(liks, lambda k, j: -1 if k == 3 else 0, 3)
    on_time, _, _ = _drive(sc, obs, _schedule(liks, lambda k, j: 0, 3))
    core, recs, _ = _drive(sc, obs, early)
    assert recs[3]["fused"] == [0, 1, 2]
    assert core.late_fused == 0 and core.too_old == 0
    np.testing.assert_allclose(core.filter.belief, on_time.filter.belief, rtol=0, atol=1e-12)

"""agents: one agent of the team, as composed parts.

- the filter (:mod:`agents.filter`), with out-of-sequence fusion of the team's likelihoods
  around it (:mod:`agents.fusion`); the one filter contract (:mod:`agents.bayes`), which the
  street particle filter (:mod:`agents.particles`) meets too;
- the planner's models (:mod:`agents.planner`, :mod:`agents.horizon`, the estimators and the
  coupling bound), its costs (:mod:`agents.costs`) and its optimiser (:mod:`agents.optimiser`);
- the decision (:mod:`agents.decision`), which sees an :class:`agents.view.AgentView`;
- the cooperation strategies (:mod:`agents.strategies`) and their round protocol
  (:mod:`agents.rounds`);
- the compiled kernels (:mod:`agents.kernels`).

:mod:`agents.core` wires them; :mod:`agents.runtime` drives the core over a transport.
"""

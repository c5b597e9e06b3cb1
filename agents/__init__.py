"""agents: one agent of the team, as composed parts.

The filter (:mod:`agents.filter`, out-of-sequence fusion in :mod:`agents.fusion`), the
planner's models (:mod:`agents.planner`, :mod:`agents.horizon`, the estimators and the
coupling bound), its costs (:mod:`agents.costs`) and optimiser (:mod:`agents.optimiser`),
the decision (:mod:`agents.decision`, seeing an :class:`agents.view.AgentView`), the
cooperation strategies (:mod:`agents.strategies`) and their round protocol
(:mod:`agents.rounds`), the compiled kernels; :mod:`agents.core` wires them and
:mod:`agents.runtime` drives the core over a transport.
"""

"""agents: the estimator (grid Bayes filter), the information measures, and (later) the
planner and the cooperation strategies of one agent."""

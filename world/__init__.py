"""world: the truth and the run's configuration.

The physical models (UAV kinematics, camera footprint, sensors, target motion on or off the
streets) are pure, vectorised functions of arrays; the world process (:mod:`world.runtime`
around :mod:`world.core`) simulates the target and the UAVs with them and serves the agents'
observations; :mod:`world.scenario` is the validated configuration every process reads.
"""

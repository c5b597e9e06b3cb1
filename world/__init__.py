"""world: the physical models (UAV kinematics, camera footprint, sensors, target motion).

Pure, vectorised functions of arrays; the world process (a later issue) is a thin shell
around them.
"""

"""Pure computation, no I/O: the robot model, actuator and friction models,
differentiators, the external-torque estimators and the wrench map.

Usable offline on recorded data; the gateway daemon and ``proprio estimate``
drive it once per control cycle.
"""

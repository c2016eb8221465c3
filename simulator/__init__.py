"""The HIL plant: the simulated arm that plays on the CAN bus.

Pinocchio forward dynamics at a fixed physics step, a richer friction than the
estimator's (LuGre), a stiff spring-damper surface the tip pushes into and slides
along, a Cartesian impedance controller tracking scripted tip waypoints, hydraulic
chamber pressures consistent with the actuator torques plus noise, and frames
encoded per the DBC.  It knows the true contact wrench.
"""

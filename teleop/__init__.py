"""Closed-loop teleoperation: the master-to-slave mapping, the simulated loop (PP vs FP)."""

"""Per-joint latest samples, written by the ingest, read as a snapshot each cycle.

Plain preallocated numpy arrays, one row per joint.  ``position_history`` keeps the
last ``history_len`` decoded positions (newest last) so the estimator can
differentiate them at the sensor period.
"""

from __future__ import annotations

import numpy as np


class JointSampleStore:
    def __init__(self, n_joints: int, history_len: int) -> None:
        self.n = n_joints
        self.position_history = np.zeros((n_joints, history_len))
        self.p_a_pa = np.zeros(n_joints)
        self.p_b_pa = np.zeros(n_joints)
        self.current_a = np.zeros(n_joints)
        self.rx_time_s = np.zeros(n_joints)  # bus timestamp of the newest frame (epoch seconds)
        self.counter = np.full(n_joints, -1, dtype=np.int64)  # last rolling counter, -1 = none yet
        self.frames = np.zeros(n_joints, dtype=np.int64)  # frames accepted per joint
        self.status_bits = np.zeros(n_joints, dtype=np.int64)  # sensor status signal of the newest frame

    def put_position(self, j: int, position: float) -> None:
        h = self.position_history[j]
        if self.frames[j] == 0:
            h[:] = position  # first sample: a flat history, derivative 0
        else:
            h[:-1] = h[1:]
            h[-1] = position

"""Closed simulation without a bus or real time: the simulated arm's frames go
straight through the same decoder, joint-state builder and estimation stage as the
daemon's, in lockstep, on simulated time.  Deterministic for a given seed; used by
tests and benchmarks to compare estimates with the simulator's ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np
from numpy.typing import NDArray

from estimator.quality import Flags, finalize
from estimator.stage import EstimationStage
from gateway import build
from gateway.config.schema import Config
from simulator.arm import SimulatedArm


@dataclass
class ClosedRun:
    """Time series (one row per control cycle): times in s, wrenches (N, N·m) in world axes at the tip."""

    t_s: NDArray[np.float64]
    wrench_true: NDArray[np.float64]  # (N, 6)
    wrench_est: NDArray[np.float64]  # (N, 6)
    tau_ext_true: NDArray[np.float64]  # (N, n)
    tau_ext_est: NDArray[np.float64]  # (N, n)
    flags: NDArray[np.int64]
    in_contact: NDArray[np.bool_]
    dq_rad_s: NDArray[np.float64]

    @property
    def valid(self) -> NDArray[np.bool_]:
        return (self.flags & int(Flags.VALID)) != 0


def run_closed(cfg: Config, duration_s: float, stage: EstimationStage | None = None, arm: SimulatedArm | None = None) -> ClosedRun:
    """Run the simulator and the estimator together for ``duration_s`` at the gateway rate.

    The sensor frame rate must equal the gateway rate here (one frame per joint per cycle).
    """
    arm = arm or SimulatedArm(cfg)
    stage = stage or build.build_stage(cfg)
    ingest = build.build_ingest(cfg)
    builder = build.build_joint_state_builder(cfg)
    dt = 1.0 / cfg.gateway.rate_hz
    if abs(arm.frame_period_s - dt) > 1e-12:
        raise ValueError("run_closed needs simulator.frame_rate_hz == gateway.rate_hz")
    steps = int(round(duration_s / dt))
    n = len(cfg.joints)
    out = ClosedRun(
        t_s=np.zeros(steps), wrench_true=np.zeros((steps, 6)), wrench_est=np.zeros((steps, 6)),
        tau_ext_true=np.zeros((steps, n)), tau_ext_est=np.zeros((steps, n)), flags=np.zeros(steps, dtype=np.int64),
        in_contact=np.zeros(steps, dtype=bool), dq_rad_s=np.zeros((steps, n)),
    )
    msgs = [can.Message(arbitration_id=c.frame_id, is_extended_id=c.is_extended, data=bytes(c.length)) for c in arm.codecs]
    started = False
    for k in range(steps):
        frames, truth = arm.tick()
        for msg, (_fid, data) in zip(msgs, frames):
            msg.data = bytearray(data)
            msg.dlc = len(data)
            msg.timestamp = truth.t_s
            ingest.handle(msg)
        builder.update(ingest.store.position_history, ingest.store.p_a_pa, ingest.store.p_b_pa, ingest.store.current_a)
        if not started:
            stage.reset(builder.q_rad, builder.dq_rad_s)
            started = True
        flags = finalize(stage.step(builder.q_rad, builder.dq_rad_s, builder.tau_m_nm, dt))
        out.t_s[k] = truth.t_s
        out.wrench_true[k] = truth.wrench_env
        out.wrench_est[k] = stage.wrench
        out.tau_ext_true[k] = truth.tau_ext_nm
        out.tau_ext_est[k] = stage.tau_ext_nm
        out.flags[k] = flags
        out.in_contact[k] = truth.in_contact
        out.dq_rad_s[k] = builder.dq_rad_s
    return out

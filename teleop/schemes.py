"""The two bilateral schemes compared: what force the master renders.

Position–position (PP, the talk's p. 5): the master is coupled to the slave's
*measured* tip position brought back through the mapping,

    f_m = −K_pp (x_m − map⁻¹(x_s)) − B_pp (ẋ_m − map⁻¹(ẋ_s)),

so any position error — the slave lagging in free space as much as the slave
blocked by the wall — is felt.  Force–position (FP, p. 6, "robot model" instead of
the F/T sensor): the master renders the slave's estimated environment force,

    f_m = force_scale · Rᵀ · F̂_env,

zero while the estimate is invalid (warming up, numeric fault, ill-conditioned).
In both the slave follows the master's position.  With K_pp = force_scale · scale
· Kp_slave the two render the same static stiffness of a wall (the slave's
impedance Kp seen through the mapping), so the comparison is fair in contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprio.core.mapping import WorkspaceMapping
from proprio.estimator.quality import INVALIDATING

SCHEMES = ("pp", "fp")


@dataclass(frozen=True)
class PPGains:
    """:param stiffness_n_per_m: K_pp at the master (N/m of master position error).
    :param damping_n_s_per_m: B_pp at the master (N·s/m)."""

    stiffness_n_per_m: float
    damping_n_s_per_m: float


class PositionPosition:
    def __init__(self, mapping: WorkspaceMapping, gains: PPGains) -> None:
        self.mapping = mapping
        self.gains = gains
        self.f_cmd_n = np.zeros(3)
        self._rt = mapping.rotation.T / mapping.scale

    def command(
        self,
        x_m: NDArray[np.float64],
        v_m: NDArray[np.float64],
        x_s_m: NDArray[np.float64],
        v_s_m_s: NDArray[np.float64],
        wrench_est: NDArray[np.float64],
        est_flags: int,
    ) -> NDArray[np.float64]:
        """Master force command (N, master axes) from the master state and the slave's measured tip (m, m/s, world)."""
        m = self.mapping
        e = x_m - self._rt @ (x_s_m - m.offset_m)
        de = v_m - self._rt @ v_s_m_s
        g = self.gains
        np.add(-g.stiffness_n_per_m * e, -g.damping_n_s_per_m * de, out=self.f_cmd_n)
        return self.f_cmd_n


class ForcePosition:
    def __init__(self, mapping: WorkspaceMapping) -> None:
        self.mapping = mapping
        self.f_cmd_n = np.zeros(3)
        self._rt = mapping.force_scale * mapping.rotation.T

    def command(
        self,
        x_m: NDArray[np.float64],
        v_m: NDArray[np.float64],
        x_s_m: NDArray[np.float64],
        v_s_m_s: NDArray[np.float64],
        wrench_est: NDArray[np.float64],
        est_flags: int,
    ) -> NDArray[np.float64]:
        """Master force command (N, master axes): the scaled estimated tip force."""
        if est_flags & int(INVALIDATING):
            self.f_cmd_n[:] = 0.0
        else:
            np.dot(self._rt, wrench_est[:3], out=self.f_cmd_n)
        return self.f_cmd_n

"""Contact and collision events from the external joint torques and the tip wrench.

Two threshold levels per signal, as an arm's vendor software has them (Franka's contact
and collision thresholds): each joint's |τ̂ext_i| (N·m) and each Cartesian axis of the
tip wrench (fx fy fz in N, tx ty tz in N·m, the wrench map's frame: tip origin, world
axes) against a *contact* level and a higher *collision* level.  A level is entered when
the signal stays at or above its threshold for ``debounce_cycles`` cycles, and left when
it falls below ``release_ratio`` × that threshold (hysteresis: no chatter at the edge).
Each change is an event (time, joint or axis, the new level, the signal's value).

Each time a joint enters *contact* (the first, and each one after it as a growing force
loads more joints), :class:`ContactIsolator` says which body is touched and where: a point force f at a point p of link b gives τ = J_p(q)ᵀ f (J_p the 3 × n point
Jacobian, zero columns for the joints beyond b), so the contact is on the most proximal
link whose best point-force fit explains τ̂ext within the torques' expected errors σ
(each joint's friction band): the weighted residual Σ ((J_pᵀ f − τ̂)_i / σ_i)² over a
grid of points along the link's segments, f by weighted least squares at each point.

:meth:`ContactDetector.update` is the per-cycle part: a few vector operations and no
Python loop while nothing changes; the per-element loop and the isolation run only on
the cycles where a level is about to change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from proprio.estimator.model import RobotModel

NONE, CONTACT, COLLISION = 0, 1, 2
LEVEL_NAMES = ("none", "contact", "collision")
AXIS_NAMES = ("fx", "fy", "fz", "tx", "ty", "tz")
SIGNIFICANT_SHARE = 0.5  # of a joint's contact level: from there its torque must be explained by the isolated link


@dataclass(frozen=True)
class ContactEvent:
    """One level change.  ``source``: "joint" or "axis"; ``name``: the joint's or the axis's
    (fx … tz); ``value``: the signed signal at the change (N·m for joints and torques, N for
    forces).  For a joint entering contact, the isolated ``link``, the contact ``point_m``
    (world, m) and the fitted ``force_n`` (world, N) when isolation found one."""

    time_s: float
    source: str
    index: int
    name: str
    level: int
    previous: int
    value: float
    link: str | None = None
    point_m: tuple[float, float, float] | None = None
    force_n: tuple[float, float, float] | None = None

    def to_plain(self) -> dict[str, object]:
        out: dict[str, object] = {
            "time_s": self.time_s,
            "source": self.source,
            "index": self.index,
            "name": self.name,
            "level": LEVEL_NAMES[self.level],
            "previous": LEVEL_NAMES[self.previous],
            "value": self.value,
        }
        if self.link is not None:
            out.update({"link": self.link, "point_m": self.point_m, "force_n": self.force_n})
        return out


class _Levels:
    """Two-level hysteresis with debounce over a vector of signals (see the module docstring)."""

    def __init__(self, contact: NDArray[np.float64], collision: NDArray[np.float64], release_ratio: float, debounce_cycles: int) -> None:
        n = contact.size
        self.thresholds = np.stack([np.full(n, np.inf), contact, collision])  # row L: level L's threshold
        self.release = release_ratio * self.thresholds
        self._contact, self._collision = self.thresholds[1], self.thresholds[2]  # views, taken once
        self.debounce = max(1, int(debounce_cycles))
        self.level = np.zeros(n, dtype=np.int8)
        self.pending = np.zeros(n, dtype=np.int32)
        self._abs = np.zeros(n)
        self._ge1 = np.zeros(n, dtype=bool)
        self._ge2 = np.zeros(n, dtype=bool)
        self._raw = np.zeros(n, dtype=np.int8)
        self._differs = np.zeros(n, dtype=bool)
        self._active = False  # a level above none, or a rise being debounced
        self._none: list[tuple[int, int, int]] = []  # the no-change answer (never appended to)

    def step(self, x: NDArray[np.float64]) -> list[tuple[int, int, int]]:
        """Feed one cycle's signals; the (index, new level, old level) changes, usually none."""
        a = np.abs(x, out=self._abs)
        np.greater_equal(a, self._contact, out=self._ge1)
        if not self._active and not self._ge1.any():  # free motion: two vector operations
            return self._none
        out = self._step(a)
        self._active = bool(self.level.any() or self.pending.any())
        return out

    def _step(self, a: NDArray[np.float64]) -> list[tuple[int, int, int]]:
        np.greater_equal(a, self._collision, out=self._ge2)
        np.add(self._ge1, self._ge2, out=self._raw, dtype=np.int8)  # 0, 1 or 2 (collision ⊂ contact; not a logical or)
        np.not_equal(self._raw, self.level, out=self._differs)
        if not self._differs.any():  # the steady state in contact
            if self.pending.any():
                self.pending[:] = 0
            return self._none
        changes = []
        for i in np.flatnonzero(self._differs).tolist():
            raw, old = int(self._raw[i]), int(self.level[i])
            if raw > old:
                self.pending[i] += 1
                if self.pending[i] >= self.debounce:
                    self.level[i] = raw
                    self.pending[i] = 0
                    changes.append((i, raw, old))
                continue
            self.pending[i] = 0
            new = old
            while new > raw and a[i] < self.release[new, i]:  # leave each level only below its release
                new -= 1
            if new != old:
                self.level[i] = new
                changes.append((i, new, old))
        return changes

    def clear(self) -> None:
        self.level[:] = 0
        self.pending[:] = 0
        self._active = False


class ContactIsolator:
    """Which link a point force touches, and where (see the module docstring).

    :param torque_std_nm: each joint's expected τ̂ext error at rest (N·m; its friction band).
    :param points_per_segment: grid points along each segment of a link (joint origin → each
        child joint's origin and each frame on the link, the tip included)."""

    def __init__(self, robot: RobotModel, torque_std_nm: NDArray[np.float64], points_per_segment: int = 11) -> None:
        self.robot = robot
        self.data = robot.new_data()
        self.w = 1.0 / np.asarray(torque_std_nm, dtype=float)
        model = robot.model
        self.links: list[tuple[str, int, list[tuple[NDArray[np.float64], NDArray[np.float64]]]]] = []
        # each moving body (tree joint j, in order from the root): its segments in joint j's frame
        for j in range(1, model.njoints):
            ends = [model.jointPlacements[c].translation.copy() for c in range(1, model.njoints) if model.parents[c] == j]
            ends += [f.placement.translation.copy() for f in model.frames if f.parentJoint == j and np.linalg.norm(f.placement.translation) > 1e-6]
            body = next((f.name for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY), model.names[j])
            segs = [(np.zeros(3), e) for e in ends] or [(np.zeros(3), np.zeros(3))]
            self.links.append((body, j, segs))
        self.grid = np.linspace(0.0, 1.0, max(2, int(points_per_segment)))

    def _point_jacobian(self, joint: int, point_local: NDArray[np.float64], q_tree: NDArray[np.float64]) -> NDArray[np.float64]:
        """3 × n (actuated) Jacobian of the point ``point_local`` (m, in joint ``joint``'s frame), world axes."""
        model, data = self.robot.model, self.data
        jac6 = pin.getFrameJacobian(model, data, joint, pin.SE3(np.eye(3), point_local), pin.LOCAL_WORLD_ALIGNED)
        lin = jac6[:3]
        G = self.robot.G
        return lin if G is None else lin @ G

    def _support(self, joint: int) -> NDArray[np.bool_]:
        """The actuated joints that a force on tree joint ``joint``'s body can load (its 6-D
        Jacobian's nonzero columns, after the chain's map for a closed chain)."""
        jac6 = pin.getJointJacobian(self.robot.model, self.data, joint, pin.LOCAL_WORLD_ALIGNED)
        G = self.robot.G
        jy = jac6 if G is None else jac6 @ G
        return np.asarray(np.abs(jy).max(axis=0) > 1e-9)

    def isolate(
        self, q_rad: NDArray[np.float64], tau_ext_nm: NDArray[np.float64], significant_nm: NDArray[np.float64], accept_chi2: float | None = None
    ) -> tuple[str, NDArray[np.float64] | None, NDArray[np.float64] | None] | None:
        """(link name, contact point (world, m), force (world, N)) of the touched link, or None
        (τ̂ext not finite, or no joint at or above ``significant_nm``).  The point and the force
        are None on a link that loads fewer than four joints: the torques of k joints are k
        equations for the force's three components and the point, so there the point is not
        determined (grips6's upper arm and forearm load two and three).

        The candidates are the links a force on which loads every joint whose |τ̂ext| is
        significant; of those, the most proximal (fewest joints loaded) whose best point-force
        fit has a weighted residual within ``accept_chi2`` (default: the number of joints),
        the best fit among links that load equally many; if none fits that well, the best
        fit of all candidates.  Links that load the same joints (a closed chain's coupler and
        forearm) cannot be told apart by joint torques: the better fit wins."""
        if not np.isfinite(tau_ext_nm).all() or not np.isfinite(q_rad).all():
            return None
        significant = np.abs(tau_ext_nm) >= significant_nm
        if not significant.any():
            return None
        model, data = self.robot.model, self.data
        G = self.robot.G
        q_tree = q_rad if G is None else G @ q_rad
        pin.computeJointJacobians(model, data, q_tree)
        tw = tau_ext_nm * self.w
        limit = float(tau_ext_nm.size if accept_chi2 is None else accept_chi2)
        fits: list[tuple[int, float, str, NDArray[np.float64], NDArray[np.float64]]] = []  # (joints loaded, residual, link, p, f)
        for body, j, segs in self.links:
            support = self._support(j)
            if (significant & ~support).any():
                continue
            link_best: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
            for a, b in segs:

                def fit(s: float, a: NDArray[np.float64] = a, b: NDArray[np.float64] = b, j: int = j) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
                    p = a + s * (b - a)
                    jt = self._point_jacobian(j, p, q_tree).T * self.w[:, None]  # n × 3, weighted
                    f, *_ = np.linalg.lstsq(jt, tw, rcond=None)
                    return float(np.sum((jt @ f - tw) ** 2)), np.asarray(data.oMi[j].act(p)), f

                rs = [fit(float(s)) for s in self.grid]
                k = min(range(len(rs)), key=lambda i: rs[i][0])
                if 0 < k < len(rs) - 1:  # the parabola through the best grid point and its neighbours
                    r0, r1, r2 = rs[k - 1][0], rs[k][0], rs[k + 1][0]
                    curv = r0 - 2.0 * r1 + r2
                    if curv > 0.0:
                        h = float(self.grid[1] - self.grid[0])
                        refined = fit(float(self.grid[k]) + 0.5 * h * (r0 - r2) / curv)
                        if refined[0] < r1:
                            rs.append(refined)
                            k = len(rs) - 1
                if link_best is None or rs[k][0] < link_best[0]:
                    link_best = rs[k]
            assert link_best is not None
            fits.append((int(support.sum()), link_best[0], body, link_best[1], link_best[2]))
        if not fits:
            return None
        good = [x for x in fits if x[1] <= limit]
        if good:
            fewest = min(x[0] for x in good)
            pick = min((x for x in good if x[0] == fewest), key=lambda x: x[1])
        else:
            pick = min(fits, key=lambda x: x[1])
        if pick[0] < 4:  # 3 force components and the point along the link: fewer equations than that
            return pick[2], None, None
        return pick[2], pick[3], pick[4]


class ContactDetector:
    """Per-joint and per-axis contact/collision levels with events (see the module docstring).

    :param joint_contact_nm, joint_collision_nm: per-joint thresholds (N·m), collision > contact.
    :param axis_contact, axis_collision: per-axis thresholds of the tip wrench (3 N, then 3 N·m).
    :param isolator: run on a joint's entering contact (None: no isolation)."""

    def __init__(
        self,
        joint_names: tuple[str, ...],
        joint_contact_nm: NDArray[np.float64],
        joint_collision_nm: NDArray[np.float64],
        axis_contact: NDArray[np.float64],
        axis_collision: NDArray[np.float64],
        release_ratio: float,
        debounce_cycles: int,
        isolator: ContactIsolator | None = None,
    ) -> None:
        self.joint_names = joint_names
        self.joints = _Levels(np.asarray(joint_contact_nm, float), np.asarray(joint_collision_nm, float), release_ratio, debounce_cycles)
        self.axes = _Levels(np.asarray(axis_contact, float), np.asarray(axis_collision, float), release_ratio, debounce_cycles)
        self.isolator = isolator
        # a joint's torque counts as the contact's from half its contact level (by default 1.5 × its
        # Coulomb friction, about the breakaway): a loaded joint still below its level must
        # still be explained, or a forearm contact reads as the upper arm's
        self._significant = SIGNIFICANT_SHARE * self.joints.thresholds[CONTACT]
        self.events: list[ContactEvent] = []  # appended by update; the consumer takes and clears them
        self.last_isolation: ContactEvent | None = None

    @property
    def joint_level(self) -> NDArray[np.int8]:
        return self.joints.level

    @property
    def axis_level(self) -> NDArray[np.int8]:
        return self.axes.level

    def max_level(self) -> int:
        return int(max(self.joints.level.max(initial=0), self.axes.level.max(initial=0)))

    def update(self, time_s: float, q_rad: NDArray[np.float64], tau_ext_nm: NDArray[np.float64], wrench: NDArray[np.float64]) -> int:
        """One cycle of valid estimates; returns how many events it appended to :attr:`events`."""
        jc = self.joints.step(tau_ext_nm)
        ac = self.axes.step(wrench)
        if not jc and not ac:
            return 0
        isolated = False
        for i, new, old in jc:
            ev = ContactEvent(time_s, "joint", i, self.joint_names[i], new, old, float(tau_ext_nm[i]))
            # each joint that enters contact says more about where the force is: isolate again
            if new >= CONTACT and old == NONE and self.isolator is not None and not isolated:
                found = self.isolator.isolate(q_rad, tau_ext_nm, self._significant)
                isolated = True
                if found is not None:
                    link, p, f = found
                    point = None if p is None else (float(p[0]), float(p[1]), float(p[2]))
                    force = None if f is None else (float(f[0]), float(f[1]), float(f[2]))
                    ev = ContactEvent(ev.time_s, ev.source, ev.index, ev.name, ev.level, ev.previous, ev.value, link, point, force)
                    self.last_isolation = ev
            self.events.append(ev)
        for i, new, old in ac:
            self.events.append(ContactEvent(time_s, "axis", i, AXIS_NAMES[i], new, old, float(wrench[i])))
        return len(jc) + len(ac)

    def release_all(self, time_s: float) -> int:
        """Back to no contact, each active level's end an event (value 0: the estimator restarts
        and its τ̂ext starts over from zero); returns how many."""
        k = 0
        for source, levels, names in (("joint", self.joints, self.joint_names), ("axis", self.axes, AXIS_NAMES)):
            for i in np.flatnonzero(levels.level).tolist():
                self.events.append(ContactEvent(time_s, source, i, names[i], NONE, int(levels.level[i]), 0.0))
                k += 1
            levels.clear()
        return k

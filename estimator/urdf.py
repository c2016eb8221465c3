"""Reading a URDF the way this project models it.

The estimator works on joint angles as real numbers, one coordinate per joint
(nq == nv): a ``continuous`` joint is a revolute joint without position limits,
not Pinocchio's unit-circle joint (nq = 2).  :func:`build_model` rewrites those
joints' type in the XML text before Pinocchio parses it and sets their position
limits to ±inf; every other reader of the URDF (the config's joint names, the
simulator's plant) goes through :func:`urdf_joints` / :func:`movable_joint_names`
so all agree on which joints move and in which order.  Joint types the project
cannot handle (``floating``, ``planar``, anything else) are an error naming the
joint.  Geometry is not read: the dynamics need none (no mesh path is resolved).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from proprio.estimator.errors import ModelError

MOVABLE_TYPES = ("revolute", "prismatic", "continuous")
_UNBOUNDED = 1.0e300  # what the rewritten XML says; the model gets ±inf after parsing


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` of a URDF as written in the file."""

    name: str
    type: str
    parent: str
    child: str
    lower: float | None  # <limit lower>, None where the file has none (or for continuous/fixed)
    upper: float | None
    effort: float | None  # <limit effort>, None where the file has none

    @property
    def movable(self) -> bool:
        return self.type != "fixed"


def parse_urdf(urdf: Path) -> ET.Element:
    """The root element; ModelError for a file that is not XML."""
    try:
        return ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as e:
        raise ModelError(f"{urdf}: not valid XML: {e}") from None


def _float(e: ET.Element | None, attr: str) -> float | None:
    if e is None or e.get(attr) is None:
        return None
    try:
        return float(e.get(attr, ""))
    except ValueError:
        return None


def _link(j: ET.Element, tag: str) -> str:
    e = j.find(tag)
    return "" if e is None else e.get("link", "")


def urdf_joints(root: ET.Element, source: str = "the URDF") -> list[UrdfJoint]:
    """Every joint of the URDF, in kinematic order (depth first from the root link, children in
    the order of their joints' names — the order Pinocchio numbers them in; for a chain, root to
    tip).  ModelError names a joint of a type the project cannot handle."""
    joints: list[UrdfJoint] = []
    for j in root.iter("joint"):
        if j.find("parent") is None and j.find("child") is None:  # e.g. <joint> inside a <transmission>
            continue
        name, jtype = j.get("name", ""), j.get("type")
        if jtype is None:
            raise ModelError(f"joint {name!r} of {source} has no type")
        if jtype not in MOVABLE_TYPES and jtype != "fixed":
            raise ModelError(
                f"joint {name!r} of {source} has type {jtype!r}: only revolute, continuous and prismatic joints (one coordinate each) and fixed joints are supported"
            )
        lim = j.find("limit")
        bounded = jtype in ("revolute", "prismatic")
        joints.append(
            UrdfJoint(
                name=name,
                type=jtype,
                parent=_link(j, "parent"),
                child=_link(j, "child"),
                lower=_float(lim, "lower") if bounded else None,
                upper=_float(lim, "upper") if bounded else None,
                effort=_float(lim, "effort"),
            )
        )
    return _kinematic_order(joints)


def _kinematic_order(joints: list[UrdfJoint]) -> list[UrdfJoint]:
    children: dict[str, list[UrdfJoint]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    roots = {j.parent for j in joints} - {j.child for j in joints}
    if len(roots) != 1:  # not a tree: the file's order (Pinocchio reports the problem)
        return joints
    order: list[UrdfJoint] = []

    def visit(link: str, depth: int) -> None:  # depth first, a link's children by joint name
        if depth > len(joints):  # a cycle
            return
        for k in sorted(children.get(link, []), key=lambda j: j.name):
            order.append(k)
            visit(k.child, depth + 1)

    visit(roots.pop(), 0)
    return order if len(order) == len(joints) else joints


def movable_joint_names(joints: list[UrdfJoint]) -> list[str]:
    return [j.name for j in joints if j.movable]


def frame_names(root: ET.Element) -> set[str]:
    """All link and joint names (the frames Pinocchio makes)."""
    return {e.get("name", "") for e in root.iter("link")} | {e.get("name", "") for e in root.iter("joint")}


def serial_xml(root: ET.Element) -> tuple[str, list[str]]:
    """The URDF's XML with every continuous joint rewritten as a revolute one with (huge)
    limits, and the names of those joints."""
    root = ET.fromstring(ET.tostring(root))  # a copy
    continuous = []
    for j in root.iter("joint"):
        if j.get("type") != "continuous":
            continue
        continuous.append(j.get("name", ""))
        j.set("type", "revolute")
        lim = j.find("limit")
        if lim is None:
            lim = ET.SubElement(j, "limit")
        lim.set("lower", repr(-_UNBOUNDED))
        lim.set("upper", repr(_UNBOUNDED))
        lim.set("effort", lim.get("effort", "0"))  # urdfdom needs both; "none" is restored below
        lim.set("velocity", lim.get("velocity", "0"))
    return ET.tostring(root, encoding="unicode"), continuous


def build_model(urdf: Path) -> pin.Model:
    """Pinocchio's model of the URDF, every movable joint one coordinate (continuous joints as
    unbounded revolute joints).  ModelError names the joint of an unsupported type."""
    root = parse_urdf(urdf)
    urdf_joints(root, urdf.name)  # the joint types
    text, continuous = serial_xml(root)
    try:
        model = pin.buildModelFromXML(text)
    except Exception as e:  # Pinocchio raises RuntimeError/ValueError with a message
        raise ModelError(f"cannot build a model from {urdf}: {e}") from e
    for name in continuous:
        if not model.existJointName(name):
            continue
        jid = model.getJointId(name)
        iq, iv = model.joints[jid].idx_q, model.joints[jid].idx_v
        model.lowerPositionLimit[iq] = -math.inf
        model.upperPositionLimit[iq] = math.inf
        src = root.find(f".//joint[@name='{name}']/limit")
        if src is None or src.get("effort") is None:  # as Pinocchio reads a continuous joint without limits
            model.effortLimit[iv] = math.inf
        if src is None or src.get("velocity") is None:
            model.velocityLimit[iv] = math.inf
    if model.nq != model.nv:  # unreachable with the types above; kept as the invariant the estimator needs
        odd = [model.names[i] for i in range(1, model.njoints) if model.joints[i].nq != 1]
        raise ModelError(f"joints {odd} of {urdf.name} are not one-coordinate joints (nq {model.nq} != nv {model.nv})")
    return model


def lock_joints(model: pin.Model, locked: dict[str, float], source: str = "the URDF") -> pin.Model:
    """``model`` with the ``locked`` joints held at the given positions (rad or m)."""
    if not locked:
        return model
    q_ref = pin.neutral(model)
    ids = []
    for name, pos in locked.items():
        if not model.existJointName(name):
            raise ModelError(f"locked joint {name!r} is not a joint of {source}")
        jid = model.getJointId(name)
        q_ref[model.joints[jid].idx_q] = float(pos)
        ids.append(jid)
    return pin.buildReducedModel(model, sorted(ids), np.asarray(q_ref, dtype=float))

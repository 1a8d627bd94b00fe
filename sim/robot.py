"""The Husky's URDF with its rigid parts merged exactly into one base link.

PyBullet's articulated-body solver pays per link for every contact, motor and constraint row,
and pybullet_data's Husky has six fixed links besides its base (``base_link`` with the chassis
box, and five massless frames that PyBullet gives 1 kg each). ``URDF_MERGE_FIXED_LINKS`` folds
them into the base but places the merged centre of mass elsewhere than the parts' (and so
changes how the skid-steered base turns). Here the merge is exact: the original is loaded once
as PyBullet loads it (its masses, its inertias computed from the collision shapes, its frames)
and the base is written with the parts' combined rigid-body inertia (world frame, ``c_i`` and
``R_i`` each part's centre of mass and principal axes, ``I_i`` its principal moments)::

    M = sum_i m_i,   c = sum_i m_i c_i / M,
    I = sum_i R_i diag(I_i) R_i^T + m_i (|d_i|^2 E - d_i d_i^T),   d_i = c_i - c

diagonalised (the inertial frame's rotation holds the principal axes), with the parts' shapes
at their places. The wheels keep PyBullet's values, so the file is loaded with
``URDF_USE_INERTIA_FROM_FILE`` and is the same rigid body on four wheels. It is built once per
process and written to the temporary directory under a name made of its content's hash (so that
processes share one file and a killed process leaves nothing behind); meshes are named by
absolute path.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

_CACHE: dict[str, Path] = {}


def husky_urdf(pb, data: str) -> Path:
    """Path of the merged Husky built from ``data``/husky/husky.urdf with the ``pybullet``
    module ``pb``; load it with ``URDF_USE_INERTIA_FROM_FILE``."""
    if data in _CACHE and _CACHE[data].is_file():
        return _CACHE[data]
    path = Path(data) / "husky" / "husky.urdf"
    try:
        xml = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise ValueError(f"robot: cannot read {path}: {e}") from e
    for mesh in xml.iter("mesh"):
        mesh.set("filename", str((path.parent / mesh.get("filename", "")).resolve()))
    c = pb.connect(pb.DIRECT)
    try:
        robot = _merge(pb, c, pb.loadURDF(str(path), physicsClientId=c), xml)
    finally:
        pb.disconnect(physicsClientId=c)
    text = ET.tostring(robot, encoding="unicode", xml_declaration=True).encode()
    out = Path(tempfile.gettempdir()) / f"layers-husky-{hashlib.sha256(text).hexdigest()[:16]}.urdf"
    if not out.is_file() or out.read_bytes() != text:
        part = out.with_name(f"{out.name}.{os.getpid()}")
        part.write_bytes(text)
        os.replace(part, out)                  # atomic: another process reads all of it or none
    _CACHE[data] = out
    log.debug("robot: wrote %s", out)
    return out


def _merge(pb, c: int, body: int, xml: ET.Element) -> ET.Element:
    """The URDF of ``body`` (loaded in client ``c`` from ``xml``, at the origin) with every link
    fixed to its base merged into the base."""
    links = {el.get("name"): el for el in xml.findall("link")}
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=c)
    com = pb.getBasePositionAndOrientation(body, physicsClientId=c)
    base = pb.getBodyInfo(body, physicsClientId=c)[0].decode()
    frames = {base: pb.multiplyTransforms(*com, *pb.invertTransform(dyn[3], dyn[4]))}
    rigid = {base: True}
    parts = [(base, dyn)]                     # links merged into the base, with PyBullet's dynamics
    movable = []
    for j in range(pb.getNumJoints(body, physicsClientId=c)):
        info = pb.getJointInfo(body, j, physicsClientId=c)
        name = info[12].decode()
        parent = base if info[16] < 0 else pb.getJointInfo(body, info[16], physicsClientId=c)[12].decode()
        frames[name] = pb.getLinkState(body, j, computeForwardKinematics=1, physicsClientId=c)[4:6]
        rigid[name] = info[2] == pb.JOINT_FIXED and rigid[parent]
        (parts if rigid[name] else movable).append((name, pb.getDynamicsInfo(body, j, physicsClientId=c)))
    to_base = pb.invertTransform(*frames[base])

    def in_base(pos, orn):
        return pb.multiplyTransforms(*to_base, pos, orn)

    out = ET.Element("robot", name=xml.get("name", "robot"))
    out.extend(xml.findall("material"))
    root = ET.SubElement(out, "link", name=base)
    masses, centres, tensors = [], [], []
    for name, d in parts:
        pos, orn = frames[name]
        for tag in ("contact", "visual", "collision"):
            for part in links[name].findall(tag):
                if tag != "contact":
                    _set_origin(part, *in_base(*pb.multiplyTransforms(pos, orn, *_origin(part, pb))), pb)
                root.append(part)
        cpos, corn = in_base(*pb.multiplyTransforms(pos, orn, d[3], d[4]))
        R = np.array(pb.getMatrixFromQuaternion(corn)).reshape(3, 3)
        masses.append(d[0])
        centres.append(cpos)
        tensors.append(R @ np.diag(d[2]) @ R.T)
    m, x = np.array(masses), np.array(centres)
    centre = m @ x / m.sum()
    inertia = sum(tensors) + sum(mi * (di @ di * np.eye(3) - np.outer(di, di)) for mi, di in zip(m, x - centre))
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    _set_inertial(root, float(m.sum()), centre, _quaternion(axes), moments, pb)
    for name, d in movable:
        _set_inertial(links[name], d[0], d[3], d[4], d[2], pb)
        out.append(links[name])
    for joint in xml.findall("joint"):
        child, parent = joint.find("child").get("link"), joint.find("parent")
        if rigid[child]:
            continue
        if rigid[parent.get("link")]:
            parent.set("link", base)
            _set_origin(joint, *in_base(*frames[child]), pb)   # a joint's frame is its child's at q = 0
        out.append(joint)
    return out


def _origin(el: ET.Element, pb) -> tuple[tuple, tuple]:
    """(xyz, quaternion) of ``el``'s ``<origin>`` (identity when absent)."""
    o = el.find("origin")
    if o is None:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    xyz = tuple(float(v) for v in o.get("xyz", "0 0 0").split())
    rpy = tuple(float(v) for v in o.get("rpy", "0 0 0").split())
    return xyz, pb.getQuaternionFromEuler(rpy)


def _set_origin(el: ET.Element, pos, orn, pb) -> None:
    for old in el.findall("origin"):
        el.remove(old)
    el.insert(0, ET.Element("origin", xyz=" ".join(repr(float(v)) for v in pos),
                            rpy=" ".join(repr(float(v)) for v in pb.getEulerFromQuaternion(orn))))


def _set_inertial(link: ET.Element, mass: float, pos, orn, moments, pb) -> None:
    for old in link.findall("inertial"):
        link.remove(old)
    el = ET.Element("inertial")
    _set_origin(el, pos, orn, pb)
    ET.SubElement(el, "mass", value=repr(float(mass)))
    ET.SubElement(el, "inertia", ixx=repr(float(moments[0])), iyy=repr(float(moments[1])),
                  izz=repr(float(moments[2])), ixy="0", ixz="0", iyz="0")
    link.insert(0, el)


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the proper rotation matrix ``R``."""
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return float(x), float(y), float(z), float(w)

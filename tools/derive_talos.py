#!/usr/bin/env python3
"""Derive the Drake model of Talos in models/talos/ from PyPI's example-robot-data.

Why a derived model (docs/architecture.md §Robot model): Drake cannot read talos_data's STL
meshes, and its grippers use <mimic> on joints that we lock anyway. This script, run once
(its output is committed):

- keeps the 22 joints the paper controls (legs 2x6, torso 2, arms 1-4 each side) and locks
  all others (neck, forearm roll, wrists, grippers) at zero;
- lumps every link attached by a locked joint into its moving ancestor (mass, centre of mass
  and inertia combined exactly), so the plant has 23 bodies instead of 60: fewer bodies is
  what makes the simulation fast. Every original link name survives as an SDFormat <frame>;
- replaces the right wrist and gripper by the ball-shaped hand of the real robot (centre
  0.10 m below arm_right_5_link, as in SEIKO's model);
- converts visual meshes to OBJ with normals (scales such as "1 -1 1" baked in);
- adds collision primitives where contact matters (sole boxes, ball hand, left-hand box),
  with compliant hydroelastic properties, and PD position-control gains per actuator.

Usage: pip install -e '.[derive]' && python tools/derive_talos.py
"""
from __future__ import annotations

import argparse
import glob
import os
import shutil
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

# Joints the paper controls; every other joint is locked at zero.
ACTUATED = (
    [f"leg_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 7)]
    + ["torso_1_joint", "torso_2_joint"]
    + [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 5)]
)
# Position-control stiffness (Nm/rad) = SEIKO's joint flexibility model
# (docs/architecture.md §Robot model).
STIFFNESS = {"leg": 5000.0, "torso": 10000.0, "arm_1": 10000.0, "arm_2": 10000.0,
             "arm_3": 5000.0, "arm_4": 10000.0}
# Links replaced by the ball hand (the real robot's right forearm end is 3D-printed).
RIGHT_HAND_REMOVED = ("arm_right_6_link", "arm_right_7_link", "wrist_right_ft_link",
                      "wrist_right_ft_tool_link") + tuple(
    f"gripper_right_{n}" for n in ("base_link", "motor_double_link", "inner_double_link",
                                  "fingertip_1_link", "fingertip_2_link", "motor_single_link",
                                  "inner_single_link", "fingertip_3_link"))
BALL_RADIUS = 0.05
BALL_OFFSET = 0.10  # centre below arm_right_5_link along its -z axis
BALL_MASS = 0.6
SOLE_SIZE = (0.21, 0.13, 0.02)  # Talos sole footprint (x, y) and a thin pad thickness
LEFT_HAND_BOX = (0.07, 0.09, 0.12)  # around the closed gripper

# Compliant-hydroelastic parameters (Drake's guide for flat-on-flat contact).
HYDRO_MODULUS = 5.0e6  # Pa
HYDRO_DISSIPATION = 20.0  # s/m (Hunt-Crossley)
HYDRO_MARGIN = 1.0e-4  # m
FRICTION = (1.0, 0.9)  # static, dynamic

PACKAGE = "multisupport_models"


def rpy_to_R(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def R_to_rpy(R):
    p = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if abs(np.cos(p)) < 1e-9:  # gimbal lock: put everything in yaw
        return 0.0, p, np.arctan2(-R[0, 1], R[1, 1])
    return np.arctan2(R[2, 1], R[2, 2]), p, np.arctan2(R[1, 0], R[0, 0])


def origin_of(el) -> np.ndarray:
    X = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        X[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
        X[:3, :3] = rpy_to_R(*[float(v) for v in o.get("rpy", "0 0 0").split()])
    return X


def pose_text(X) -> str:
    r, p, y = R_to_rpy(X[:3, :3])
    vals = list(X[:3, 3]) + [r, p, y]
    return " ".join(f"{v:.9g}" if abs(v) > 1e-12 else "0" for v in vals)


@dataclass
class Inertial:
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    I: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # about com, link axes

    def moved(self, X):
        """This inertia expressed in a parent frame with X = X_parent_link."""
        R = X[:3, :3]
        return Inertial(self.mass, R @ self.com + X[:3, 3], R @ self.I @ R.T)

    def __add__(self, o):
        m = self.mass + o.mass
        if m == 0:
            return Inertial()
        c = (self.mass * self.com + o.mass * o.com) / m

        def shift(x):
            d = x.com - c
            return x.I + x.mass * (d @ d * np.eye(3) - np.outer(d, d))

        return Inertial(m, c, shift(self) + shift(o))


def read_inertial(link) -> Inertial:
    el = link.find("inertial")
    if el is None:
        return Inertial()
    X = origin_of(el)
    i = el.find("inertia")
    I = np.array([[float(i.get("ixx")), float(i.get("ixy")), float(i.get("ixz"))],
                  [float(i.get("ixy")), float(i.get("iyy")), float(i.get("iyz"))],
                  [float(i.get("ixz")), float(i.get("iyz")), float(i.get("izz"))]])
    return Inertial(float(el.find("mass").get("value")), X[:3, 3].copy(),
                    X[:3, :3] @ I @ X[:3, :3].T)


@dataclass
class Visual:
    X: np.ndarray  # pose in the lumped body frame
    mesh: str  # source STL path, relative to talos_data
    scale: tuple
    rgba: tuple


@dataclass
class Body:
    name: str
    inertial: Inertial
    visuals: list
    frames: dict  # original link name -> X_body_link


def find_talos_data() -> str:
    hits = glob.glob(os.path.join(sys.prefix, "**", "robots", "talos_data"), recursive=True)
    if not hits:
        sys.exit("talos_data not found: pip install example-robot-data")
    return hits[0]


# Fraction of each visual mesh's triangles kept: the head camera renders on the CPU here, and
# its time grows with the triangles in view (140k in talos_data → about 30k).
DECIMATE_KEEP = 0.2
DECIMATE_MIN_FACES = 1500


def convert_mesh(src: str, scale: tuple, dst: str) -> None:
    import trimesh

    m = trimesh.load(src, force="mesh")
    if len(m.faces) > DECIMATE_MIN_FACES:  # needs the fast-simplification package
        m = m.simplify_quadric_decimation(percent=1.0 - DECIMATE_KEEP)
    m.apply_scale(scale)  # a negative scale mirrors; trimesh keeps faces outward
    if np.linalg.det(np.diag(scale)) < 0:
        m.invert()
    m.merge_vertices()
    with open(dst, "w") as f:
        f.write(trimesh.exchange.obj.export_obj(m, include_normals=True, include_texture=False,
                                                mtl_name=None, header=None))


def derive(src_dir: str, out_dir: str) -> None:
    urdf = os.path.join(src_dir, "robots", "talos_reduced.urdf")
    root = ET.parse(urdf).getroot()
    colors = {m.get("name"): tuple(float(v) for v in m.find("color").get("rgba").split())
              for m in root.findall("material") if m.find("color") is not None}
    links = {l.get("name"): l for l in root.findall("link")}
    joints = root.findall("joint")
    child_joint = {j.find("child").get("link"): j for j in joints}

    def lumped_parent(name):
        """The moving body that `name` belongs to, and X_body_name."""
        X = np.eye(4)
        while name in child_joint and child_joint[name].get("name") not in ACTUATED:
            j = child_joint[name]
            X = origin_of(j) @ X
            name = j.find("parent").get("link")
        return name, X

    bodies: dict[str, Body] = {}
    for name, link in links.items():
        if name in RIGHT_HAND_REMOVED:
            continue
        body, X = lumped_parent(name)
        b = bodies.setdefault(body, Body(body, Inertial(), [], {}))
        b.inertial = b.inertial + read_inertial(link).moved(X)
        b.frames[name] = X
        for v in link.findall("visual"):
            mesh = v.find("geometry/mesh")
            if mesh is None:
                continue
            fn = mesh.get("filename").split("talos_data/")[-1]
            scale = tuple(float(s) for s in mesh.get("scale", "1 1 1").split())
            mat = v.find("material")
            rgba = colors.get(mat.get("name") if mat is not None else "", (0.7, 0.7, 0.7, 1.0))
            b.visuals.append(Visual(X @ origin_of(v), fn, scale, rgba))

    # The ball hand: a sphere on the right forearm (lumped into arm_right_4_link).
    fa_body, X_fa = lumped_parent("arm_right_5_link")
    X_ball = X_fa.copy()
    X_ball[:3, 3] = X_fa[:3, 3] + X_fa[:3, :3] @ np.array([0, 0, -BALL_OFFSET])
    ball_I = 0.4 * BALL_MASS * BALL_RADIUS**2 * np.eye(3)
    bodies[fa_body].inertial = bodies[fa_body].inertial + Inertial(BALL_MASS, X_ball[:3, 3], ball_I)
    bodies[fa_body].frames["right_hand_ball"] = X_ball
    lh_body, X_lh = lumped_parent("gripper_left_base_link")

    mesh_dir = os.path.join(out_dir, "meshes")
    os.makedirs(mesh_dir, exist_ok=True)
    mesh_names = {}
    for b in bodies.values():
        for v in b.visuals:
            key = (v.mesh, v.scale)
            if key not in mesh_names:
                base = os.path.splitext(os.path.basename(v.mesh))[0].lower()
                suffix = "" if v.scale == (1.0, 1.0, 1.0) else "_mirrored"
                name = f"{os.path.basename(os.path.dirname(v.mesh))}_{base}{suffix}.obj"
                convert_mesh(os.path.join(src_dir, v.mesh), v.scale, os.path.join(mesh_dir, name))
                mesh_names[key] = name

    def hydro(resolution):
        return (f"<drake:proximity_properties><drake:compliant_hydroelastic/>"
                f"<drake:hydroelastic_modulus>{HYDRO_MODULUS:g}</drake:hydroelastic_modulus>"
                f"<drake:mesh_resolution_hint>{resolution}</drake:mesh_resolution_hint>"
                f"<drake:hunt_crossley_dissipation>{HYDRO_DISSIPATION:g}</drake:hunt_crossley_dissipation>"
                f"<drake:hydroelastic_margin>{HYDRO_MARGIN:g}</drake:hydroelastic_margin>"
                f"<drake:mu_static>{FRICTION[0]}</drake:mu_static>"
                f"<drake:mu_dynamic>{FRICTION[1]}</drake:mu_dynamic>"
                f"</drake:proximity_properties>")

    out = ['<?xml version="1.0"?>',
           "<!-- Derived by tools/derive_talos.py from example-robot-data's talos_data",
           "     (Apache-2.0, PAL Robotics; see LICENSE and README.md here). Do not edit. -->",
           '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">', '<model name="talos">']
    for b in bodies.values():
        inr = b.inertial
        I = inr.I
        out.append(f'<link name="{b.name}">')
        if b.name in child_joint:
            # URDF semantics: a child link's frame is its joint's frame.
            out.append(f'<pose relative_to="{child_joint[b.name].get("name")}"/>')
        out.append(f"<inertial><pose>{' '.join(f'{c:.9g}' for c in inr.com)} 0 0 0</pose>"
                   f"<mass>{inr.mass:.9g}</mass><inertia><ixx>{I[0,0]:.9g}</ixx><ixy>{I[0,1]:.9g}</ixy>"
                   f"<ixz>{I[0,2]:.9g}</ixz><iyy>{I[1,1]:.9g}</iyy><iyz>{I[1,2]:.9g}</iyz>"
                   f"<izz>{I[2,2]:.9g}</izz></inertia></inertial>")
        for k, v in enumerate(b.visuals):
            r, g, bl, a = v.rgba
            out.append(f'<visual name="visual_{k}"><pose>{pose_text(v.X)}</pose><geometry><mesh>'
                       f"<uri>package://{PACKAGE}/talos/meshes/{mesh_names[(v.mesh, v.scale)]}</uri>"
                       f"</mesh></geometry><material><diffuse>{r} {g} {bl} {a}</diffuse></material></visual>")
        if b.name in ("leg_left_6_link", "leg_right_6_link"):
            side = "left" if "left" in b.name else "right"
            X = b.frames[f"{side}_sole_link"].copy()
            X[:3, 3] += X[:3, :3] @ np.array([0, 0, SOLE_SIZE[2] / 2])  # pad's bottom on the sole
            out.append(f'<collision name="{side}_sole"><pose>{pose_text(X)}</pose><geometry><box>'
                       f"<size>{' '.join(map(str, SOLE_SIZE))}</size></box></geometry>{hydro(0.02)}</collision>")
        if b.name == fa_body:
            out.append(f'<collision name="right_hand_ball"><pose>{pose_text(X_ball)}</pose>'
                       f"<geometry><sphere><radius>{BALL_RADIUS}</radius></sphere></geometry>"
                       f"{hydro(0.02)}</collision>")
            out.append(f'<visual name="right_hand_ball"><pose>{pose_text(X_ball)}</pose>'
                       f"<geometry><sphere><radius>{BALL_RADIUS}</radius></sphere></geometry>"
                       f"<material><diffuse>0.85 0.45 0.15 1</diffuse></material></visual>")
        if b.name == lh_body:
            X = X_lh.copy()
            X[:3, 3] += X[:3, :3] @ np.array([0, 0, -0.07])
            out.append(f'<collision name="left_hand_box"><pose>{pose_text(X)}</pose><geometry><box>'
                       f"<size>{' '.join(map(str, LEFT_HAND_BOX))}</size></box></geometry>"
                       f"{hydro(0.03)}</collision>")
        out.append("</link>")
    for b in bodies.values():
        for fname, X in b.frames.items():
            if fname == b.name:
                continue
            out.append(f'<frame name="{fname}" attached_to="{b.name}"><pose relative_to="{b.name}">'
                       f"{pose_text(X)}</pose></frame>")
    X_lh_tool = X_lh.copy()
    X_lh_tool[:3, 3] += X_lh[:3, :3] @ np.array([0, 0, -0.10])
    out.append(f'<frame name="left_hand_tool" attached_to="{lh_body}"><pose relative_to="{lh_body}">'
               f"{pose_text(X_lh_tool)}</pose></frame>")
    for j in joints:
        if j.get("name") not in ACTUATED:
            continue
        parent, child = j.find("parent").get("link"), j.find("child").get("link")
        pb, X_pb = lumped_parent(parent)
        lim = j.find("limit")
        axis = j.find("axis").get("xyz")
        name = j.get("name")
        group = "leg" if name.startswith("leg") else "torso" if name.startswith("torso") else \
            f"arm_{name.split('_')[2]}"
        kp = STIFFNESS[group]
        kd = 0.02 * kp  # ~critically damped for the link inertias seen by these joints
        out.append(f'<joint name="{name}" type="revolute"><parent>{pb}</parent><child>{child}</child>'
                   f'<pose relative_to="{pb}">{pose_text(X_pb @ origin_of(j))}</pose>'
                   f'<axis><xyz expressed_in="{child}">{axis}</xyz><limit>'
                   f"<lower>{lim.get('lower')}</lower><upper>{lim.get('upper')}</upper>"
                   f"<effort>{lim.get('effort')}</effort><velocity>{lim.get('velocity')}</velocity>"
                   f"</limit><dynamics><damping>0</damping></dynamics></axis>"
                   f'<drake:controller_gains p="{kp:g}" d="{kd:g}"/></joint>')
        # A joint's child frame must be the body's own frame, which holds for actuated joints.
        assert child in bodies, child
    out += ["</model>", "</sdf>"]
    with open(os.path.join(out_dir, "talos.sdf"), "w") as f:
        f.write("\n".join(out) + "\n")

    lic = glob.glob(os.path.join(sys.prefix, "lib", "python*", "site-packages",
                                 "example_robot_data-*.dist-info", "licenses", "LICENSE"))
    if lic:
        shutil.copy(lic[0], os.path.join(out_dir, "LICENSE.example-robot-data"))
    total = sum(b.inertial.mass for b in bodies.values())
    print(f"wrote {out_dir}/talos.sdf: {len(bodies)} bodies, {len(ACTUATED)} actuated joints, "
          f"{len(mesh_names)} meshes, mass {total:.2f} kg")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--talos-data", default=None, help="talos_data directory (default: found)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "models", "talos"))
    a = ap.parse_args()
    derive(a.talos_data or find_talos_data(), os.path.abspath(a.out))

"""MJCF of the simulated Panda's world: the planner's URDF, made drivable, on a table with boxes.

MuJoCo reads the URDF itself (``package://`` URIs resolved, visual meshes discarded: they are
COLLADA files MuJoCo cannot read; the collision meshes and the fingers' boxes remain), but a URDF
has no actuators. What this module adds around the imported robot:

- per arm joint, a position servo and a velocity servo (a PD controller with the commanded
  velocity as feed-forward: a position servo's own damping would make the arm lag its command)
  plus rotor armature, and gravity compensation as the real Panda's controller does;
- per finger, a position servo whose force limit the driver sets per command (the grasp force);
  the URDF's mimic joint arrives as an equality that couples the fingers like the real gripper;
- collision bits so the robot's links do not collide with each other (their convex hulls overlap
  at rest) but do with the table and the objects;
- the robot placed at the calibration's pose, so the MuJoCo world is the task frame.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from workers.panda.config import PandaModelConfig, SimDriverConfig, SimObject
from workers.panda.model import resolved_urdf

BASE_BODY = "panda_base"
TCP_SITE = "tcp"
TABLE_GEOM = "table"

#: contype / conaffinity bits: robot geoms touch the world (table, objects) but not each other.
ROBOT_BITS = (2, 1)
WORLD_BITS = (1, 3)


def arm_position_actuator(joint: str) -> str:
    return joint


def arm_velocity_actuator(joint: str) -> str:
    return f"{joint}_velocity"


def finger_actuator(joint: str) -> str:
    return joint


def object_body(name: str) -> str:
    return f"object_{name}"


def _v(values) -> str:
    return " ".join(f"{float(x):.9g}" for x in values)


def robot_mjcf(model: PandaModelConfig) -> str:
    """The URDF as MuJoCo imports it (MJCF text, no actuators yet)."""
    import mujoco

    urdf = resolved_urdf(model)
    start = urdf.index("<robot")
    end = urdf.index(">", start) + 1
    # MuJoCo's URDF extension: keep every link as its own body (the TCP stays addressable), read
    # the mesh paths as they are, drop the COLLADA visuals.
    ext = '<mujoco><compiler discardvisual="true" fusestatic="false" strippath="false"/></mujoco>'
    spec = mujoco.MjSpec.from_string(urdf[:end] + ext + urdf[end:])
    return spec.to_xml()


def scene_xml(cfg: SimDriverConfig, extra_worldbody: str = "", extra_equality: str = "") -> str:
    """The whole world as MJCF text; ``extra_worldbody`` is appended inside <worldbody> (cameras,
    a task's cloth…), ``extra_equality`` inside <equality> (e.g. a cloth grasp's connect)."""
    robot = ET.fromstring(robot_mjcf(cfg.model))
    assets = robot.find("asset")
    link0 = robot.find("worldbody/body")
    equality = robot.find("equality")
    arm = cfg.arm
    joints = {j.get("name"): j for j in link0.iter("joint")}
    for body in link0.iter("body"):
        if arm.gravity_compensation:
            body.set("gravcomp", "1")
    for name in cfg.model.arm_joints:
        joints[name].set("armature", f"{arm.armature:.9g}")
    for geom in link0.iter("geom"):
        geom.set("contype", str(ROBOT_BITS[0]))
        geom.set("conaffinity", str(ROBOT_BITS[1]))
    finger_bodies = {b.get("name"): b for b in link0.iter("body") if b.find("joint") is not None
                     and b.find("joint").get("name") in cfg.model.finger_joints}
    for body in finger_bodies.values():
        for geom in body.findall("geom"):
            geom.set("friction", f"{arm.finger_friction:.9g} 0.005 0.0001")
            geom.set("condim", "4")  # torsional friction: a pinched cube does not spin
            geom.set("solref", _v(arm.finger_solref))
            geom.set("solimp", _v(arm.finger_solimp))
    tcp = next(b for b in link0.iter("body") if b.get("name") == cfg.model.tcp_frame)
    ET.SubElement(tcp, "site", name=TCP_SITE, size="0.005", rgba="1 1 1 0.5", group="3")

    ph = cfg.physics
    cal = cfg.calibration
    actuators = []
    for i, name in enumerate(cfg.model.arm_joints):
        lo, hi = joints[name].get("range").split()
        actuators.append(f'<position name="{arm_position_actuator(name)}" joint="{name}" kp="{arm.kp[i]:.9g}" ctrlrange="{lo} {hi}"/>')
    for i, name in enumerate(cfg.model.arm_joints):
        actuators.append(f'<velocity name="{arm_velocity_actuator(name)}" joint="{name}" kv="{arm.kv[i]:.9g}"/>')
    for name in cfg.model.finger_joints:
        lo, hi = joints[name].get("range").split()
        actuators.append(
            f'<position name="{finger_actuator(name)}" joint="{name}" kp="{arm.finger_kp:.9g}" kv="{arm.finger_kv:.9g}" '
            f'ctrlrange="{lo} {hi}" forcerange="{-arm.finger_max_force:.9g} {arm.finger_max_force:.9g}"/>'
        )
    objects = "".join(_object(o) for o in cfg.objects)
    return f"""<mujoco model="panda_sim">
  <compiler angle="radian"/>
  <option timestep="{ph.timestep}" integrator="{ph.integrator}" iterations="{ph.iterations}" cone="{ph.cone}"
          gravity="{_v(ph.gravity)}"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" specular="0 0 0"/>
  </visual>
  {ET.tostring(assets, encoding="unicode")}
  <worldbody>
    <geom name="{TABLE_GEOM}" type="plane" size="3 3 0.1" rgba="{_v(cfg.table_rgba)}" friction="{cfg.table_friction} 0.005 0.0001"
          contype="{WORLD_BITS[0]}" conaffinity="{WORLD_BITS[1]}"/>
    <body name="{BASE_BODY}" pos="{_v(cal.position)}" euler="0 0 {cal.yaw:.9g}">
      {ET.tostring(link0, encoding="unicode")}
    </body>{objects}
    {extra_worldbody}
  </worldbody>
  <equality>
    {"".join(ET.tostring(e, encoding="unicode") for e in (equality if equality is not None else []))}{extra_equality}
  </equality>
  <actuator>
    {(chr(10) + "    ").join(actuators)}
  </actuator>
</mujoco>"""


def _object(o: SimObject) -> str:
    half = [s / 2 for s in o.size]
    return f"""
    <body name="{object_body(o.name)}" pos="{_v(o.position)}" euler="0 0 {math.radians(o.yaw_deg):.9g}">
      <freejoint name="{object_body(o.name)}"/>
      <geom type="box" size="{_v(half)}" mass="{o.mass:.9g}" rgba="{_v(o.rgba)}" friction="{o.friction:.9g} 0.005 0.0001"
            condim="4" contype="{WORLD_BITS[0]}" conaffinity="{WORLD_BITS[1]}"/>
    </body>"""


def boxes_from_task(task_cfg, starts) -> tuple[SimObject, ...]:
    """ThreeBoxes' cubes (``workers.sim.config.ThreeBoxesConfig``) as simulator objects named
    ``box0``…, resting on the table at x = ``starts`` along the task's line (y = 0)."""
    b = task_cfg.boxes
    return tuple(
        SimObject(name=f"box{i}", size=(b.size,) * 3, position=(float(x), 0.0, b.size / 2), mass=b.mass,
                  friction=b.friction, rgba=rgba)
        for i, (x, rgba) in enumerate(zip(starts, b.rgbas))
    )


def camera_xml(camera_cfg, name: str = "fixed") -> str:
    """A ``<camera>`` placed like a task's fixed camera (``workers.sim.config.CameraConfig``), to
    pass as ``extra_worldbody``: the policy then sees this world as it saw the task in training."""
    from workers.sim.scene import camera_frame

    pos, right, up = camera_frame(camera_cfg)
    return f'<camera name="{name}" pos="{_v(pos)}" xyaxes="{_v(right)} {_v(up)}" fovy="{camera_cfg.fovy_deg}"/>'

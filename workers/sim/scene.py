"""MJCF text of each task's world, built from its config (z up, ground plane at z = 0).

Shared parts: options and visual quality (shadows and multisampling off, which makes a 32×32
offscreen frame cost ≈1 ms on CPU instead of ≈57), the ground, a fixed camera, k mocap pickers
(visual spheres with no collision) each with one inactive ``connect`` equality that the pickers
module retargets at run time. Task parts: the flexcomp cloth (edge equalities, no self-collision),
the plank, the boxes.
"""

from __future__ import annotations

import math

import numpy as np

from workers.sim.config import (
    CameraConfig,
    ClothConfig,
    ClothFoldConfig,
    DryClothConfig,
    PickerConfig,
    ThreeBoxesConfig,
)

CLOTH_NAME = "cloth"
CAMERA_NAME = "fixed"
PLANK_NAME = "plank"
#: Offscreen buffer at least this big (width, height), so larger frames can be rendered to look at.
DEBUG_FRAME = (640, 480)


def picker_body_name(i: int) -> str:
    return f"picker{i}"


def grasp_equality_name(i: int, patch: int = 0) -> str:
    """Picker i's grasp equality, or (``patch`` >= 1) one of those holding the rest of its patch."""
    return f"grasp{i}" if patch == 0 else f"grasp{i}_patch{patch}"


def box_body_name(i: int) -> str:
    return f"box{i}"


def _v(values) -> str:
    return " ".join(f"{float(x):.9g}" for x in values)


def camera_frame(cam: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera position and its x (right) and y (up) axes; MuJoCo cameras look along -z."""
    az, el = math.radians(cam.azimuth_deg), math.radians(cam.elevation_deg)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    pos = np.asarray(cam.lookat) - cam.distance * forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return pos, right, up


def cloth_viscosity(c: ClothConfig) -> float:
    """The medium's viscosity that slows each free particle at ``c.drag`` per second.

    MuJoCo's viscous force on a body is 6 pi viscosity r v, with r the mean half-side of its
    equivalent inertia box; flexcomp gives each vertex body the inertia of a box of half-side
    ``inertiabox`` (tested). Each particle weighs mass / n^2, so a free particle's velocity decays
    at 6 pi viscosity r / m_particle per second.
    """
    particle_mass = c.mass / c.resolution**2
    return c.drag * particle_mass / (6.0 * math.pi * c.inertia_box)


def _header(cfg, extra_assets: str = "", viscosity: float = 0.0) -> str:
    ph = cfg.physics
    cam = cfg.camera
    return f"""
  <option timestep="{cfg.timestep:.9g}" integrator="{ph.integrator}" solver="{ph.solver}"
          iterations="{ph.iterations}" ls_iterations="{ph.ls_iterations}" tolerance="{ph.tolerance}"
          cone="{ph.cone}" gravity="{_v(ph.gravity)}" viscosity="{viscosity:.9g}"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(cam.width, DEBUG_FRAME[0])}" offheight="{max(cam.height, DEBUG_FRAME[1])}" fovy="{cam.fovy_deg}"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" specular="0 0 0"/>
  </visual>
  <asset>{extra_assets}</asset>"""


def _ground_and_camera(cfg) -> str:
    pos, right, up = camera_frame(cfg.camera)
    return f"""
    <geom name="ground" type="plane" size="5 5 0.1" rgba="{_v(cfg.ground_rgba)}"
          friction="{cfg.ground_friction} 0.005 0.0001"/>
    <camera name="{CAMERA_NAME}" pos="{_v(pos)}" xyaxes="{_v(right)} {_v(up)}" fovy="{cfg.camera.fovy_deg}"/>"""


def _pickers(pk: PickerConfig, k: int) -> str:
    out = []
    for i in range(k):
        out.append(
            f"""
    <body name="{picker_body_name(i)}" mocap="true" pos="{_v(home_position(pk, i, k))}">
      <geom type="sphere" size="{pk.marker_radius}" rgba="{_v(pk.marker_rgba)}" contype="0" conaffinity="0"/>
    </body>"""
        )
    return "".join(out)


def home_position(pk: PickerConfig, i: int, k: int) -> np.ndarray:
    """Picker i's rest position: spread along x around ``pk.home``."""
    offset = (i - (k - 1) / 2.0) * pk.home_spacing
    return np.asarray(pk.home, dtype=float) + np.array([offset, 0.0, 0.0])


def _grasp_equalities(pk: PickerConfig, k: int, initial_target: str, patch_size: int = 1) -> str:
    """Per picker one inactive connect equality, and ``patch_size`` - 1 more for the rest of a
    grasped patch; the pickers retarget them at run time."""
    rows = [
        f'    <connect name="{grasp_equality_name(i, j)}" body1="{picker_body_name(i)}" body2="{initial_target}"'
        f' anchor="0 0 0" active="false" solimp="{_v(pk.grasp_solimp)}" solref="{_v(pk.grasp_solref)}"/>'
        for i in range(k)
        for j in range(patch_size)
    ]
    return "\n".join(rows)


def _cloth(c: ClothConfig) -> str:
    n = c.resolution
    spacing = c.spacing
    z = c.particle_radius + 1e-3
    fr = c.friction
    return f"""
    <flexcomp name="{CLOTH_NAME}" type="grid" dim="2" count="{n} {n} 1" spacing="{spacing:.9g} {spacing:.9g} {spacing:.9g}"
              pos="0 0 {z:.9g}" mass="{c.mass}" inertiabox="{c.inertia_box}" radius="{c.particle_radius}" rgba="{_v(c.rgba)}">
      <edge equality="true" damping="{c.edge_damping}" solref="{c.edge_timeconst:.9g} 1" solimp="{_v(c.stretch_solimp)}"/>
      <contact selfcollide="none" condim="3" friction="{fr} 0.005 0.0001"/>
    </flexcomp>"""


def cloth_vertex_body(i: int) -> str:
    return f"{CLOTH_NAME}_{i}"


def cloth_fold_xml(cfg: ClothFoldConfig, num_pickers: int) -> str:
    return f"""<mujoco model="cloth_fold">{_header(cfg, viscosity=cloth_viscosity(cfg.cloth))}
  <worldbody>{_ground_and_camera(cfg)}{_pickers(cfg.pickers, num_pickers)}{_cloth(cfg.cloth)}
  </worldbody>
  <equality>
{_grasp_equalities(cfg.pickers, num_pickers, cloth_vertex_body(0), cfg.grasp_patch_size)}
  </equality>
</mujoco>"""


def dry_cloth_xml(cfg: DryClothConfig, num_pickers: int) -> str:
    p = cfg.plank
    common = f'rgba="{_v(p.rgba)}" friction="{p.friction} 0.005 0.0001" priority="1"'
    if p.shape == "capsule":
        r = p.thickness / 2
        plank = f"""
    <geom name="{PLANK_NAME}" type="capsule" fromto="{_v((p.x, -p.length / 2, p.top - r))} {_v((p.x, p.length / 2, p.top - r))}"
          size="{r}" {common}/>"""
    else:
        plank_pos = (p.x, 0.0, p.top - p.height / 2)
        plank = f"""
    <geom name="{PLANK_NAME}" type="box" pos="{_v(plank_pos)}" size="{_v((p.thickness / 2, p.length / 2, p.height / 2))}"
          {common}/>"""
    return f"""<mujoco model="dry_cloth">{_header(cfg, viscosity=cloth_viscosity(cfg.cloth))}
  <worldbody>{_ground_and_camera(cfg)}{plank}{_pickers(cfg.pickers, num_pickers)}{_cloth(cfg.cloth)}
  </worldbody>
  <equality>
{_grasp_equalities(cfg.pickers, num_pickers, cloth_vertex_body(0), cfg.grasp_patch_size)}
  </equality>
</mujoco>"""


def three_boxes_xml(cfg: ThreeBoxesConfig, num_pickers: int) -> str:
    b = cfg.boxes
    h = b.size / 2
    boxes = []
    for i, (x, rgba) in enumerate(zip(cfg.goals, b.rgbas)):
        boxes.append(
            f"""
    <body name="{box_body_name(i)}" pos="{x} 0 {h}">
      <freejoint/>
      <geom type="box" size="{h} {h} {h}" mass="{b.mass}" rgba="{_v(rgba)}" friction="{b.friction} 0.005 0.0001"/>
    </body>"""
        )
    goals = "".join(
        f"""
    <site name="goal{i}" type="box" pos="{x} 0 0.0005" size="{h} {h} 0.0005" rgba="{_v(rgba[:3])} 0.35"/>"""
        for i, (x, rgba) in enumerate(zip(cfg.goals, b.rgbas))
    )
    return f"""<mujoco model="three_boxes">{_header(cfg)}
  <worldbody>{_ground_and_camera(cfg)}{goals}{"".join(boxes)}{_pickers(cfg.pickers, num_pickers)}
  </worldbody>
  <equality>
{_grasp_equalities(cfg.pickers, num_pickers, box_body_name(0))}
  </equality>
</mujoco>"""

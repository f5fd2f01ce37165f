"""A task's own world with the simulated Panda in it, for the deploy stage.

The training env (``workers.sim``) stays the source of truth for everything task-specific: the
world's parts are taken from the task's own MJCF (its camera, goal marks, cloth, plank), the
boxes become the driver's objects, and a variant's initial state is copied from an env that was
reset to it. Back the other way, ``store`` copies the robot world's objects into an env, so the
task's own performance metric and scripted policies read the robot's world unchanged.

Grasping: the fingers really grasp the boxes; the cloth (which does not collide with the arm,
like the pickers) is held, as by the pickers, by a ``connect`` equality from the TCP to the
nearest particle within the task's grasp radius, made when a grasp closes and undone when the
gripper opens.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import workers.sim  # noqa: F401, I001  (before mujoco: it sets the headless GL backend this world renders with)
import mujoco
import numpy as np

from workers.panda.config import SimDriverConfig
from workers.panda.messages import GripperCommand
from workers.panda.sim_driver import SimPandaDriver
from workers.panda.sim_scene import TCP_SITE, boxes_from_task
from workers.sim import scene as task_scene
from workers.sim.tasks import TASKS

CLOTH_GRASP = "cloth_grasp"
#: Contact bits of the cloth: it touches the table and the plank, never the robot (whose geoms are
#: contype 2, conaffinity 1; see ``sim_scene``).
CLOTH_BITS = (4, 1)


def _task_parts(task_cfg) -> str:
    """The worldbody elements of the task's own MJCF that the robot world takes over: every one
    but the ground (the driver's table), the pickers (the robot replaces them) and the boxes
    (the driver's objects)."""
    task = TASKS[task_cfg.task](task_cfg, 1)
    world = ET.fromstring(task.build_xml()).find("worldbody")
    keep = []
    for el in world:
        name = el.get("name", "")
        if el.tag == "body":
            continue  # pickers and boxes
        if el.tag == "geom" and name == "ground":
            continue
        if el.tag == "flexcomp":
            contact = el.find("contact")
            contact.set("contype", str(CLOTH_BITS[0]))
            contact.set("conaffinity", str(CLOTH_BITS[1]))
        keep.append(ET.tostring(el, encoding="unicode"))
    return "\n    ".join(keep)


def world_driver_config(task_cfg, base: SimDriverConfig) -> SimDriverConfig:
    """``base`` with the task's table and, for ThreeBoxes, its boxes (placed per variant later)."""
    update = {"table_rgba": task_cfg.ground_rgba, "table_friction": task_cfg.ground_friction, "objects": ()}
    if task_cfg.task == "three_boxes":
        update["objects"] = boxes_from_task(task_cfg, task_cfg.goals)
    return base.model_copy(update=update)


class TaskWorldDriver(SimPandaDriver):
    def __init__(self, task_cfg, cfg: SimDriverConfig):
        self.task_cfg = task_cfg
        cloth = task_cfg.task != "three_boxes"
        equality = ""
        if cloth:
            equality = (f'<connect name="{CLOTH_GRASP}" body1="{cfg.model.tcp_frame}" '
                        f'body2="{task_scene.cloth_vertex_body(0)}" anchor="0 0 0" active="false" '
                        f'solimp="{" ".join(map(str, task_cfg.pickers.grasp_solimp))}" '
                        f'solref="{" ".join(map(str, task_cfg.pickers.grasp_solref))}"/>')
        super().__init__(world_driver_config(task_cfg, cfg), _task_parts(task_cfg), equality)
        m = self.model
        self._cloth = None
        if cloth:
            # The training world's air drag; its timestep is not taken (the arm's servos need the
            # driver's smaller one).
            m.opt.viscosity = task_scene.cloth_viscosity(task_cfg.cloth)
            flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, task_scene.CLOTH_NAME)
            adr, num = m.flex_vertadr[flex], m.flex_vertnum[flex]
            bodies = m.flex_vertbodyid[adr:adr + num].copy()
            jnt = m.body_jntadr[bodies]
            self._cloth = {
                "verts": slice(int(adr), int(adr + num)),
                "bodies": bodies,
                "rest": m.body_pos[bodies].copy(),
                "qpos": m.jnt_qposadr[jnt][:, None] + np.arange(3)[None, :],
                "qvel": m.jnt_dofadr[jnt][:, None] + np.arange(3)[None, :],
                "eq": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, CLOTH_GRASP),
                "tcp_body": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, cfg.model.tcp_frame),
            }
        self.held_particle: int | None = None
        self._renderer: mujoco.Renderer | None = None

    # -- state, both ways ----------------------------------------------------------------------
    def load(self, env) -> None:
        """Start an episode from ``env``'s current (just reset) state: arm at home, gripper
        open, the objects where the env has them, at rest."""
        boxes = None
        if self._cloth is None:
            pos = env.task.objects(env.physics)
            boxes = {f"box{i}": tuple(float(x) for x in p) for i, p in enumerate(pos)}
        self.reset(objects=boxes)
        if self._cloth is not None:
            with self._lock:
                c = self._cloth
                self.data.eq_active[c["eq"]] = 0
                self.data.qpos[c["qpos"]] = env.physics.particles() - c["rest"]
                self.data.qvel[c["qvel"]] = 0.0
                mujoco.mj_forward(self.model, self.data)
        self.held_particle = None

    def store(self, env) -> None:
        """Copy this world's objects into ``env``'s physics (for its metric and scripts)."""
        if self._cloth is None:
            for body, pose in zip(env.task.box_ids(env.physics), self.object_poses()):
                env.physics.set_free_body(int(body), np.array(pose.position), pose.quaternion)
            mujoco.mj_forward(env.physics.m, env.physics.d)
        else:
            env.physics.set_particles(self.particles())

    def particles(self) -> np.ndarray:
        with self._lock:
            mujoco.mj_forward(self.model, self.data)  # flexvert_xpos lags a step after mj_step
            return self.data.flexvert_xpos[self._cloth["verts"]].copy()

    def objects(self) -> np.ndarray:
        """What the task manipulates, as the env's ``particles`` observation has it."""
        if self._cloth is not None:
            return self.particles()
        return np.array([p.position for p in self.object_poses()])

    # -- the cloth grasp -----------------------------------------------------------------------
    def apply_gripper_command(self, cmd: GripperCommand) -> None:
        super().apply_gripper_command(cmd)
        if self._cloth is None:
            return
        with self._lock:
            c = self._cloth
            if cmd.mode == "move":
                self.data.eq_active[c["eq"]] = 0
                self.held_particle = None
                return
            mujoco.mj_forward(self.model, self.data)
            tcp = self.data.site_xpos[self._tcp_site]
            verts = self.data.flexvert_xpos[c["verts"]]
            dist = np.linalg.norm(verts - tcp, axis=1)
            j = int(np.argmin(dist))
            if dist[j] > self.task_cfg.pickers.grasp_radius:
                return
            # Anchor at the particle's current place in the TCP's frame: the constraint starts
            # satisfied, nothing jumps.
            R = self.data.xmat[c["tcp_body"]].reshape(3, 3)
            eq = c["eq"]
            self.model.eq_obj2id[eq] = int(c["bodies"][j])
            self.model.eq_data[eq, 0:3] = R.T @ (verts[j] - self.data.xpos[c["tcp_body"]])
            self.model.eq_data[eq, 3:6] = 0.0
            self.data.eq_active[eq] = 1
            self.held_particle = j
            self._grasped = True

    # -- what a camera and a viewer see ------------------------------------------------------------
    def render(self, width: int, height: int) -> np.ndarray:
        """The task's fixed camera (the one the policy was trained with), (H, W, 3) uint8."""
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        with self._lock:
            self._renderer.update_scene(self.data, camera=task_scene.CAMERA_NAME)
            return np.array(self._renderer.render(), dtype=np.uint8, copy=True)

    def link_transforms(self, parent: str = "world") -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """Every robot body (URDF link names) and the TCP in the world, as /tf entries
        (parent, child, xyz, quat xyzw): what Foxglove needs to draw the robot from its URDF."""
        m, d = self.model, self.data
        out = []
        with self._lock:
            for b in range(1, m.nbody):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or ""
                if not name.startswith("panda_"):
                    continue
                w, x, y, z = d.xquat[b]
                out.append((parent, name, d.xpos[b].copy(), np.array([x, y, z, w])))
            q = np.empty(4)
            mujoco.mju_mat2Quat(q, d.site_xmat[self._tcp_site])
            out.append((parent, TCP_SITE, d.site_xpos[self._tcp_site].copy(), np.array([q[1], q[2], q[3], q[0]])))
        return out

    def close(self) -> None:
        super().close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

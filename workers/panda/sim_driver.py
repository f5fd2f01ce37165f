"""A simulated Panda driver: the MuJoCo world of ``sim_scene`` behind the robot's bus keys.

It behaves like a robot driver that is also the clock. A joint command advances the physics by
the command's duration, moving the servo targets linearly from the previous command to the new
one, then publishes the joint state echoing that command; so a lockstep executor runs the
simulation as fast as it can step, and a realtime one runs it in real time. A gripper command
runs until the fingers stop (on an object, or at the target width) and is answered once, when
complete. With no command, the driver repeats its states as a heartbeat without advancing time.

Callbacks only queue what arrives: one thread owns the physics, so a slow step never stalls the
bus, and a malformed message is logged and dropped, never fatal.

Run one on its own: ``python -m workers.panda.sim_driver --connect tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import logging
import queue
import signal
import threading

import mujoco
import numpy as np

from orchestrator.bus.session import DEFAULT_ENDPOINT, open_session, undeclare_all
from workers.panda.config import SimDriverConfig
from workers.panda.keys import RobotKeys
from workers.panda.messages import (
    BadMessage,
    GripperCommand,
    GripperState,
    JointCommand,
    JointState,
    ObjectPose,
    SimSceneState,
    check_dof,
)
from workers.panda.sim_scene import (
    TCP_SITE,
    arm_position_actuator,
    arm_velocity_actuator,
    finger_actuator,
    object_body,
    scene_xml,
)

log = logging.getLogger("mail.panda.sim_driver")

#: Consecutive physics steps the fingers must be slow for before a gripper motion counts as done.
GRIPPER_STILL_STEPS = 10


class SimPandaDriver:
    def __init__(self, cfg: SimDriverConfig = SimDriverConfig(), extra_worldbody: str = "", extra_equality: str = ""):
        self.cfg = cfg
        self.keys = RobotKeys(cfg.robot, cfg.prefix)
        self.xml = scene_xml(cfg, extra_worldbody, extra_equality)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        name = mujoco.mj_name2id
        self._arm_qpos = np.array([m.jnt_qposadr[name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in cfg.model.arm_joints])
        self._arm_qvel = np.array([m.jnt_dofadr[name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in cfg.model.arm_joints])
        self._finger_qpos = np.array([m.jnt_qposadr[name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in cfg.model.finger_joints])
        self._finger_qvel = np.array([m.jnt_dofadr[name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in cfg.model.finger_joints])
        def actuators(names) -> np.ndarray:
            return np.array([name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names])

        self._pos_act = actuators(arm_position_actuator(j) for j in cfg.model.arm_joints)
        self._vel_act = actuators(arm_velocity_actuator(j) for j in cfg.model.arm_joints)
        self._finger_act = actuators(finger_actuator(j) for j in cfg.model.finger_joints)
        self._finger_range = m.jnt_range[[name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in cfg.model.finger_joints]]
        self._objects = {o.name: name(m, mujoco.mjtObj.mjOBJ_BODY, object_body(o.name)) for o in cfg.objects}
        self._object_qpos = {o: m.jnt_qposadr[m.body_jntadr[b]] for o, b in self._objects.items()}
        self._object_qvel = {o: m.jnt_dofadr[m.body_jntadr[b]] for o, b in self._objects.items()}
        self._tcp_site = name(m, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
        self._lock = threading.RLock()
        self._queue: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._entities: list = []
        self._session = None
        self._seq = 0
        self._joint_echo: tuple[str | None, int | None] = (None, None)
        self._gripper_echo: tuple[str | None, int | None] = (None, None)
        self._grasped = False
        self.commands = 0
        self.bad_messages = 0
        self.reset()

    # -- world -------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None, gripper_width: float | None = None,
              objects: dict[str, tuple[float, float, float]] | None = None) -> None:
        """Arm at ``q`` (default home), fingers at ``gripper_width``, objects at their configured
        (or given) positions, at rest, time zero."""
        with self._lock:
            m, d = self.model, self.data
            mujoco.mj_resetData(m, d)
            q = np.asarray(self.cfg.model.home if q is None else q, dtype=float)
            d.qpos[self._arm_qpos] = q
            half = self._clamp_finger((self.cfg.initial_gripper_width if gripper_width is None else gripper_width) / 2)
            d.qpos[self._finger_qpos] = half
            for o in self.cfg.objects:
                adr = self._object_qpos[o.name]
                pos = objects.get(o.name, o.position) if objects else o.position
                d.qpos[adr:adr + 3] = pos
                yaw = np.radians(o.yaw_deg)
                d.qpos[adr + 3:adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            d.ctrl[self._pos_act] = q
            d.ctrl[self._vel_act] = 0.0
            d.ctrl[self._finger_act] = half
            self._target = q.copy()
            self._grasped = False
            mujoco.mj_forward(m, d)

    def _clamp_finger(self, q: float) -> float:
        return float(np.clip(q, self._finger_range[0, 0], self._finger_range[0, 1]))

    @property
    def q(self) -> np.ndarray:
        return np.array(self.data.qpos[self._arm_qpos])

    @property
    def gripper_width(self) -> float:
        return float(np.sum(self.data.qpos[self._finger_qpos]))

    @property
    def sim_time(self) -> float:
        return float(self.data.time)

    def tcp_position(self) -> np.ndarray:
        """TCP position in the world (= task frame)."""
        return np.array(self.data.site_xpos[self._tcp_site])

    def object_poses(self) -> list[ObjectPose]:
        with self._lock:
            out = []
            for o, adr in self._object_qpos.items():
                qp = self.data.qpos[adr:adr + 7]
                out.append(ObjectPose(name=o, position=tuple(float(x) for x in qp[:3]),
                                      quaternion=tuple(float(x) for x in qp[3:7])))
            return out

    def object_position(self, name: str) -> np.ndarray:
        adr = self._object_qpos[name]
        return np.array(self.data.qpos[adr:adr + 3])

    # -- physics -----------------------------------------------------------------------------
    def apply_joint_command(self, cmd: JointCommand) -> None:
        """Move the servo targets from the last command to this one over its duration."""
        check_dof(cmd, len(self._arm_qpos))
        m, d = self.model, self.data
        arm = self.cfg.arm
        duration = min(cmd.duration_s, arm.max_command_duration_s)
        n = max(1, int(round(duration / m.opt.timestep)))
        lo, hi = m.actuator_ctrlrange[self._pos_act].T
        q_to = np.clip(np.asarray(cmd.positions, dtype=float), lo, hi)
        with self._lock:
            q_from = self._target
            d.ctrl[self._vel_act] = cmd.velocities
            for i in range(n):
                d.ctrl[self._pos_act] = q_from + (i + 1) / n * (q_to - q_from)
                mujoco.mj_step(m, d)
            d.ctrl[self._vel_act] = 0.0
            self._target = q_to
            self._joint_echo = (cmd.source, cmd.seq)

    def apply_gripper_command(self, cmd: GripperCommand) -> None:
        """Ramp the fingers at the commanded speed, then wait until they stop."""
        m, d = self.model, self.data
        arm = self.cfg.arm
        goal = self._clamp_finger(cmd.width / 2)
        force = min(cmd.force, arm.finger_max_force) if cmd.mode == "grasp" else arm.finger_max_force
        dt = m.opt.timestep
        finger_speed = cmd.speed / 2
        with self._lock:
            m.actuator_forcerange[self._finger_act] = (-force, force)
            d.ctrl[self._pos_act] = self._target
            d.ctrl[self._vel_act] = 0.0
            ctrl = float(d.ctrl[self._finger_act[0]])
            still = 0
            t_end = d.time + arm.gripper_max_time_s
            while d.time < t_end:
                ctrl += float(np.clip(goal - ctrl, -finger_speed * dt, finger_speed * dt))
                d.ctrl[self._finger_act] = ctrl
                mujoco.mj_step(m, d)
                width_rate = abs(float(np.sum(d.qvel[self._finger_qvel])))
                still = still + 1 if (ctrl == goal and width_rate < arm.gripper_settle_speed) else 0
                if still >= GRIPPER_STILL_STEPS:
                    break
            self._grasped = cmd.mode == "grasp" and self.gripper_width > arm.grasp_min_width
            self._gripper_echo = (cmd.source, cmd.seq)

    def step_idle(self, seconds: float) -> None:
        """Advance the world holding the last targets (objects settle)."""
        with self._lock:
            for _ in range(max(1, int(round(seconds / self.model.opt.timestep)))):
                mujoco.mj_step(self.model, self.data)

    # -- messages ----------------------------------------------------------------------------
    def joint_state(self) -> JointState:
        with self._lock:
            self._seq += 1
            return JointState(robot=self.cfg.robot, seq=self._seq, names=list(self.cfg.model.arm_joints),
                              positions=self.q.tolist(), velocities=self.data.qvel[self._arm_qvel].tolist(),
                              command_source=self._joint_echo[0], command_seq=self._joint_echo[1], sim_time=self.sim_time)

    def gripper_state(self) -> GripperState:
        with self._lock:
            self._seq += 1
            return GripperState(robot=self.cfg.robot, seq=self._seq, width=self.gripper_width, moving=False,
                                grasped=self._grasped, command_source=self._gripper_echo[0],
                                command_seq=self._gripper_echo[1])

    def scene_state(self) -> SimSceneState:
        return SimSceneState(robot=self.cfg.robot, sim_time=self.sim_time, objects=self.object_poses())

    # -- bus ---------------------------------------------------------------------------------
    def serve(self, session) -> SimPandaDriver:
        """Answer on the bus until ``close``: subscribers, publishers and the physics thread."""
        if self._thread is not None:
            return self
        self._session = session
        self._joint_pub = session.declare_publisher(self.keys.joint_state)
        self._gripper_pub = session.declare_publisher(self.keys.gripper_state)
        self._entities = [
            self._joint_pub,
            self._gripper_pub,
            session.declare_subscriber(self.keys.joint_command, lambda s: self._queue.put(("joint", s.payload.to_bytes()))),
            session.declare_subscriber(self.keys.gripper_command, lambda s: self._queue.put(("gripper", s.payload.to_bytes()))),
            session.declare_queryable(self.keys.sim_scene, self._on_scene_query),
        ]
        self._thread = threading.Thread(target=self._loop, name=f"sim-driver-{self.cfg.robot}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._queue.put((None, None))
            self._thread.join(timeout=5.0)
            self._thread = None
        undeclare_all(self._entities)

    def __enter__(self) -> SimPandaDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_scene_query(self, query) -> None:
        try:
            query.reply(query.key_expr, self.scene_state().encode())
        except Exception as e:
            log.warning("scene query failed: %s", e)

    def _loop(self) -> None:
        while True:
            try:
                kind, payload = self._queue.get(timeout=self.cfg.idle_publish_s)
            except queue.Empty:
                self._publish(joint=True, gripper=True)
                continue
            if kind is None:
                return
            try:
                if kind == "joint":
                    cmd = JointCommand.decode(payload)
                    self._check_robot(cmd.robot)
                    self.apply_joint_command(cmd)
                    self.commands += 1
                    self._publish(joint=True)
                else:
                    gcmd = GripperCommand.decode(payload)
                    self._check_robot(gcmd.robot)
                    self.apply_gripper_command(gcmd)
                    self.commands += 1
                    self._publish(gripper=True)
            except BadMessage as e:
                self.bad_messages += 1
                log.warning("dropped a malformed %s command: %s", kind, e)
            except Exception:
                log.exception("sim driver failed on a %s command", kind)

    def _check_robot(self, robot: str) -> None:
        if robot != self.cfg.robot:
            raise BadMessage(f"command for robot {robot!r} on {self.cfg.robot!r}'s key")

    def _publish(self, joint: bool = False, gripper: bool = False) -> None:
        try:
            if joint:
                self._joint_pub.put(self.joint_state().encode())
            if gripper:
                self._gripper_pub.put(self.gripper_state().encode())
        except Exception as e:  # the session is closing
            log.debug("publish failed: %s", e)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m workers.panda.sim_driver", description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", default=None, help=f"zenoh endpoint (default {DEFAULT_ENDPOINT})")
    ap.add_argument("--mode", default="client", choices=("client", "peer", "router"))
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--config", help="SimDriverConfig as a JSON file")
    ap.add_argument("--wait", type=float, default=30.0, help="s to wait for the router")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = SimDriverConfig.model_validate_json(open(args.config).read()) if args.config else SimDriverConfig()
    connect = args.connect or ([] if args.mode == "router" else [DEFAULT_ENDPOINT])
    # SIGTERM and Ctrl-C end the driver the same way: undeclared and closed, so the process
    # exits instead of hanging on a zenoh callback still declared.
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    driver = SimPandaDriver(cfg)
    with open_session(args.mode, listen=args.listen, connect=connect, wait_s=args.wait) as session:
        driver.serve(session)
        log.info("simulated %s on %s", cfg.robot, driver.keys.base)
        try:
            done.wait()
        except KeyboardInterrupt:
            pass
        finally:
            driver.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

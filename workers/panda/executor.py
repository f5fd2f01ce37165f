"""The deploy executor: plans each action and streams it to a robot driver over zenoh.

Safety rests on three rules. A plan is complete and checked before its first command goes out
(``ActionPlanner``). Every command must be answered in time: in ``lockstep`` pacing the next
command waits for the driver's state echoing the last one (a simulator then runs as fast as it
can step); in ``realtime`` pacing commands leave on the wall clock and the driver's states must
stay fresh. And the arm must follow: a joint further from its command than the configured
tracking error stops everything. On any of these the executor sends one last command to hold the
measured posture, marks itself stopped, and raises; it moves nothing more until ``reset``.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from orchestrator.bus.session import undeclare_all
from workers.panda.config import ExecutorConfig
from workers.panda.errors import DriverError, DriverTimeout, ExecutorStopped
from workers.panda.keys import RobotKeys
from workers.panda.messages import BadMessage, GripperCommand, GripperState, JointCommand, JointState, check_dof
from workers.panda.planner import ActionPlan, ActionPlanner
from workers.panda.trajectory import ArmMotion, GripperMotion
from workers.panda.waypoints import PickPlaceAction

log = logging.getLogger("mail.panda.executor")

#: Commands remembered to compare a late (realtime) state with the command it answers.
TRACKING_HISTORY = 256


@dataclass(frozen=True)
class GripperResult:
    waypoint: str
    mode: str
    width: float  # m, where the fingers stopped
    grasped: bool
    wall_s: float


@dataclass
class ExecutionReport:
    """What happened while one plan ran: commanded vs measured joints, per control tick."""

    plan: ActionPlan
    commanded: np.ndarray  # (N, 7)
    measured: np.ndarray  # (N, 7), the state answering each command
    waypoints: list[str]  # (N,) the waypoint each tick belongs to
    stamps: np.ndarray  # (N,) wall time each answer arrived
    sim_times: np.ndarray  # (N,) the driver's simulated time (NaN for a real robot)
    gripper: list[GripperResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def tracking_error(self) -> np.ndarray:
        """Per tick, the largest joint deviation from its command (rad)."""
        if not len(self.commanded):
            return np.empty(0)
        return np.max(np.abs(self.measured - self.commanded), axis=1)

    @property
    def grasped(self) -> bool | None:
        """Whether the action's grasp closed on something (None: the plan has no grasp)."""
        grasps = [g for g in self.gripper if g.mode == "grasp"]
        return grasps[-1].grasped if grasps else None


class PandaExecutor:
    """Drives one robot; use as a context manager (or ``open``/``close``) on an open session."""

    def __init__(self, session, cfg: ExecutorConfig = ExecutorConfig(), planner: ActionPlanner | None = None):
        self.session = session
        self.cfg = cfg
        self.planner = planner or ActionPlanner(cfg.planner)
        self.keys = RobotKeys(cfg.link.robot, cfg.link.prefix)
        self.source = f"exec-{uuid.uuid4().hex[:12]}"
        self.arm_joints = list(cfg.planner.model.arm_joints)
        self._cv = threading.Condition()
        self._joint: JointState | None = None
        self._joint_at = 0.0
        self._gripper: GripperState | None = None
        self._seq = 0
        self._stopped: str | None = None
        self._entities: list = []
        self.bad_messages = 0

    # -- bus ---------------------------------------------------------------------------------
    def open(self) -> PandaExecutor:
        if not self._entities:
            s = self.session
            self._cmd_pub = s.declare_publisher(self.keys.joint_command)
            self._grip_pub = s.declare_publisher(self.keys.gripper_command)
            self._entities = [
                self._cmd_pub,
                self._grip_pub,
                s.declare_subscriber(self.keys.joint_state, self._on_joint_state),
                s.declare_subscriber(self.keys.gripper_state, self._on_gripper_state),
            ]
        return self

    def close(self) -> None:
        undeclare_all(self._entities)

    def __enter__(self) -> PandaExecutor:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_joint_state(self, sample) -> None:
        try:
            st = JointState.decode(sample.payload.to_bytes())
            check_dof(st, len(self.arm_joints))
            if st.names != self.arm_joints:
                raise BadMessage(f"JointState: joints {st.names}, expected {self.arm_joints}")
            if st.robot != self.keys.robot:
                raise BadMessage(f"JointState: robot {st.robot!r} on {self.keys.robot!r}'s key")
        except BadMessage as e:
            self.bad_messages += 1
            log.warning("dropped a malformed joint state: %s", e)
            return
        with self._cv:
            self._joint = st
            self._joint_at = time.monotonic()
            self._cv.notify_all()

    def _on_gripper_state(self, sample) -> None:
        try:
            st = GripperState.decode(sample.payload.to_bytes())
        except BadMessage as e:
            self.bad_messages += 1
            log.warning("dropped a malformed gripper state: %s", e)
            return
        with self._cv:
            self._gripper = st
            self._cv.notify_all()

    # -- state -------------------------------------------------------------------------------
    @property
    def joint_state(self) -> JointState | None:
        return self._joint

    @property
    def gripper_state(self) -> GripperState | None:
        return self._gripper

    @property
    def stopped(self) -> str | None:
        """Why the executor stopped, or None while it may move."""
        return self._stopped

    def reset(self) -> None:
        """Allow motion again after a stop (the caller has dealt with its cause)."""
        self._stopped = None

    def wait_for_driver(self, timeout_s: float | None = None) -> JointState:
        """The driver's first joint state, or ``DriverTimeout``."""
        timeout_s = self.cfg.link.connect_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            if not self._cv.wait_for(lambda: self._joint is not None, timeout_s):
                raise DriverTimeout(f"no joint state on {self.keys.joint_state} within {timeout_s:g} s: is the driver running?",
                                    robot=self.keys.robot)
            return self._joint

    def current_q(self) -> np.ndarray:
        st = self._joint or self.wait_for_driver()
        return np.array(st.positions)

    # -- motion ------------------------------------------------------------------------------
    def plan(self, action: PickPlaceAction, index: int = 0) -> ActionPlan:
        return self.planner.plan(action, self.current_q(), index)

    def execute(self, action: PickPlaceAction, index: int = 0) -> ExecutionReport:
        """Plan ``action`` from the measured posture and run it (``UnreachableError`` moves nothing)."""
        self._check_running()
        return self.run(self.plan(action, index))

    def go_home(self) -> ExecutionReport:
        self._check_running()
        return self.run(self.planner.plan_joints(self.planner.home, self.current_q(), "home"))

    def hold(self, seconds: float) -> ExecutionReport:
        """Keep commanding the measured posture (a simulated world goes on: things settle)."""
        self._check_running()
        q = self.current_q()
        dt = self.cfg.planner.motion.dt
        n = max(1, int(round(seconds / dt)))
        motion = ArmMotion("hold", np.repeat(q[None, :], n, axis=0), dt, self.planner.kin.fk(q), 0.0, 0.0, 0.0, 0.0)
        return self.run(ActionPlan(None, None, float("nan"), [motion], [], q, q, 0.0, float("nan"), 0.0))

    def run(self, plan: ActionPlan) -> ExecutionReport:
        self._check_running()
        t0 = time.monotonic()
        rows: dict[str, list] = {"cmd": [], "meas": [], "wp": [], "stamp": [], "sim": []}
        gripper: list[GripperResult] = []
        q_prev = np.asarray(plan.q_start, dtype=float)
        for step in plan.steps:
            if isinstance(step, GripperMotion):
                gripper.append(self._run_gripper(step, plan.index))
            else:
                q_prev = self._run_arm(step, q_prev, plan.index, rows)
        return ExecutionReport(
            plan,
            np.array(rows["cmd"]).reshape(-1, len(self.arm_joints)),
            np.array(rows["meas"]).reshape(-1, len(self.arm_joints)),
            rows["wp"],
            np.array(rows["stamp"]),
            np.array(rows["sim"], dtype=float),
            gripper,
            time.monotonic() - t0,
        )

    def _check_running(self) -> None:
        if self._stopped is not None:
            raise ExecutorStopped(f"the executor stopped ({self._stopped}); reset() it to move again")

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _run_arm(self, motion: ArmMotion, q_prev: np.ndarray, action: int | None, rows: dict[str, list]) -> np.ndarray:
        link = self.cfg.link
        realtime = link.pacing == "realtime"
        t_start = time.monotonic()
        sent: dict[int, np.ndarray] = {}
        for k, q in enumerate(motion.q):
            if realtime:
                delay = t_start + k * motion.dt - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            seq = self._next_seq()
            cmd = JointCommand(robot=self.keys.robot, source=self.source, seq=seq, positions=q.tolist(),
                               velocities=((q - q_prev) / motion.dt).tolist(), duration_s=motion.dt)
            sent[seq] = q
            sent.pop(seq - TRACKING_HISTORY, None)
            self._cmd_pub.put(cmd.encode())
            st = self._await_state(seq, realtime, action, motion.waypoint)
            meas = np.array(st.positions)
            # In realtime pacing the freshest state may answer an earlier command: compare with that one.
            ref = sent.get(st.command_seq, q) if st.command_source == self.source else q
            err = float(np.max(np.abs(meas - ref)))
            rows["cmd"].append(q)
            rows["meas"].append(meas)
            rows["wp"].append(motion.waypoint)
            rows["stamp"].append(time.time())
            rows["sim"].append(np.nan if st.sim_time is None else st.sim_time)
            if err > link.max_tracking_error:
                self._stop(f"tracking error {err:.3f} rad")
                raise DriverError(f"a joint is {err:.3f} rad from its command (limit {link.max_tracking_error:g} rad): "
                                  "the arm does not follow", robot=self.keys.robot, action=action, waypoint=motion.waypoint)
            q_prev = q
        return q_prev

    def _await_state(self, seq: int, realtime: bool, action: int | None, waypoint: str) -> JointState:
        timeout = self.cfg.link.state_timeout_s
        with self._cv:
            if realtime:
                if self._joint is not None and time.monotonic() - self._joint_at <= timeout:
                    return self._joint
                ok = self._cv.wait_for(lambda: self._joint is not None and time.monotonic() - self._joint_at <= timeout, timeout)
            else:
                ok = self._cv.wait_for(lambda: self._answers(self._joint, seq), timeout)
            st = self._joint
        if not ok:
            self._stop("driver timeout")
            what = "no fresh joint state" if realtime else f"joint command {seq} not answered"
            raise DriverTimeout(f"{what} within {timeout:g} s on {self.keys.joint_state}: the executor stopped",
                                robot=self.keys.robot, action=action, waypoint=waypoint)
        return st

    def _answers(self, st: JointState | GripperState | None, seq: int) -> bool:
        return st is not None and st.command_source == self.source and st.command_seq is not None and st.command_seq >= seq

    def _run_gripper(self, g: GripperMotion, action: int | None) -> GripperResult:
        link = self.cfg.link
        seq = self._next_seq()
        t0 = time.monotonic()
        cmd = GripperCommand(robot=self.keys.robot, source=self.source, seq=seq, mode=g.mode, width=g.width,
                             speed=g.speed, force=g.force)
        self._grip_pub.put(cmd.encode())
        with self._cv:
            ok = self._cv.wait_for(lambda: self._answers(self._gripper, seq) and not self._gripper.moving,
                                   link.gripper_timeout_s)
            st = self._gripper
        if not ok:
            self._stop("gripper timeout")
            raise DriverTimeout(f"gripper command {seq} ({g.mode} to {g.width * 1e3:.0f} mm) not completed within "
                                f"{link.gripper_timeout_s:g} s on {self.keys.gripper_state}: the executor stopped",
                                robot=self.keys.robot, action=action, waypoint=g.waypoint)
        if not st.ok:
            self._stop("gripper error")
            raise DriverError(f"the gripper reports an error: {st.error}", robot=self.keys.robot, action=action,
                              waypoint=g.waypoint)
        return GripperResult(g.waypoint, g.mode, st.width, st.grasped, time.monotonic() - t0)

    def _stop(self, reason: str) -> None:
        """Stop moving: one last command holding the measured posture, then nothing more."""
        self._stopped = reason
        st = self._joint
        if st is None or not self._entities:
            return
        try:
            hold = JointCommand(robot=self.keys.robot, source=self.source, seq=self._next_seq(), positions=st.positions,
                                velocities=[0.0] * len(st.positions), duration_s=self.cfg.planner.motion.dt)
            self._cmd_pub.put(hold.encode())
        except Exception as e:  # the bus itself may be what failed
            log.warning("could not send the hold command: %s", e)
        log.error("executor for %s stopped: %s", self.keys.robot, reason)

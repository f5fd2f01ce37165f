"""The executor ⇄ driver link over real zenoh sessions: round trip, validation, timeouts."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from workers.panda.config import DriverLinkConfig, ExecutorConfig, SimDriverConfig
from workers.panda.errors import DriverTimeout, ExecutorStopped
from workers.panda.executor import PandaExecutor
from workers.panda.keys import RobotKeys
from workers.panda.messages import BadMessage, GripperState, JointCommand, JointState, SimSceneState
from workers.panda.sim_driver import SimPandaDriver
from workers.panda.waypoints import OPEN, PRE_GRASP, PickPlaceAction

ARM = [f"panda_joint{i}" for i in range(1, 8)]
HOME = [0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398]


class EchoDriver:
    """A stand-in robot that answers the first ``answer`` joint commands, then goes silent."""

    def __init__(self, session, answer: int, robot: str = "panda"):
        self.keys = RobotKeys(robot)
        self.answer = answer
        self.received: list[JointCommand] = []
        self.gripper_commands = 0
        self._lock = threading.Lock()
        self._pub = session.declare_publisher(self.keys.joint_state)
        self._subs = [
            session.declare_subscriber(self.keys.joint_command, self._on_command),
            session.declare_subscriber(self.keys.gripper_command, self._on_gripper),
        ]
        self._q = list(HOME)
        self._seq = 0
        self._closed = False

    def state(self, cmd: JointCommand | None = None) -> JointState:
        self._seq += 1
        return JointState(robot=self.keys.robot, seq=self._seq, names=ARM, positions=self._q, velocities=[0.0] * 7,
                          command_source=cmd.source if cmd else None, command_seq=cmd.seq if cmd else None)

    def announce(self) -> None:
        with self._lock:  # the command callback puts on the same publisher from zenoh's thread
            self._pub.put(self.state().encode())

    def announce_to(self, ex: PandaExecutor, attempts: int = 50) -> None:
        """Publish the state until the executor has it: a put before zenoh has matched the
        executor's subscriber is dropped, as for any publisher."""
        for _ in range(attempts):
            self.announce()
            try:
                ex.wait_for_driver(timeout_s=0.1)
                return
            except DriverTimeout:
                continue
        ex.wait_for_driver(timeout_s=0.1)

    def _on_command(self, sample) -> None:
        cmd = JointCommand.decode(sample.payload.to_bytes())
        with self._lock:
            if self._closed:
                return
            self.received.append(cmd)
            if len(self.received) <= self.answer:
                self._q = list(cmd.positions)
                self._pub.put(self.state(cmd).encode())

    def _on_gripper(self, sample) -> None:
        self.gripper_commands += 1  # never answered

    def close(self) -> None:
        """A callback may still be running on zenoh's thread after its subscriber is undeclared:
        the publisher goes under the callbacks' lock (undeclaring it while a callback puts on it
        raised "Already borrowed")."""
        for s in self._subs:
            s.undeclare()
        with self._lock:
            self._closed = True
            self._pub.undeclare()


def _executor_cfg(**link) -> ExecutorConfig:
    return ExecutorConfig(link=DriverLinkConfig(**{"connect_timeout_s": 5.0, "state_timeout_s": 0.5, **link}))


def test_round_trip_with_the_simulated_driver(bus, planner):
    driver_side, exec_side = bus
    with SimPandaDriver(SimDriverConfig()) as driver, PandaExecutor(exec_side, _executor_cfg(), planner) as ex:
        driver.serve(driver_side)
        st = ex.wait_for_driver()
        assert st.names == ARM and st.positions == pytest.approx(HOME)
        # A small joint move, answered command by command, tracked closely.
        goal = np.array(HOME) + np.array([0.1, 0.05, 0.0, -0.05, 0.0, 0.05, 0.1])
        rep = ex.run(planner.plan_joints(goal, ex.current_q()))
        assert len(rep.commanded) == len(rep.measured) == len(rep.plan.joint_samples()) > 10
        assert rep.tracking_error.max() < 0.02
        assert np.all(np.diff(rep.sim_times) > 0)  # every command advanced the simulation
        assert ex.current_q() == pytest.approx(goal, abs=2e-3)
        # The scene queryable answers with the objects' poses.
        replies = list(exec_side.get(ex.keys.sim_scene, timeout=2.0))
        scene = SimSceneState.decode(replies[0].ok.payload.to_bytes())
        assert [o.name for o in scene.objects] == ["cube"]
        assert scene.objects[0].position == pytest.approx((0.5, 0.0, 0.025), abs=1e-3)


def test_malformed_messages_are_dropped_not_fatal(bus, planner):
    driver_side, exec_side = bus
    with SimPandaDriver(SimDriverConfig()) as driver, PandaExecutor(exec_side, _executor_cfg(), planner) as ex:
        driver.serve(driver_side)
        ex.wait_for_driver()
        keys = ex.keys
        exec_side.put(keys.joint_command, b"{not json")
        exec_side.put(keys.joint_command, JointCommand(robot="panda", source="x", seq=1, positions=[0.0] * 3,
                                                       velocities=[0.0] * 3, duration_s=0.02).encode())
        exec_side.put(keys.gripper_command, b'{"robot": "panda"}')
        driver_side.put(keys.joint_state, b'{"robot": "panda", "seq": -1}')
        deadline = time.monotonic() + 3.0
        while (driver.bad_messages < 3 or ex.bad_messages < 1) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert driver.bad_messages == 3 and ex.bad_messages >= 1
        assert driver.q == pytest.approx(HOME)  # nothing moved
        rep = ex.hold(0.1)  # and both ends still work
        assert len(rep.measured) == 5


def test_a_driver_that_stops_answering_stops_the_executor(bus, planner):
    driver_side, exec_side = bus
    fake = EchoDriver(driver_side, answer=10)
    try:
        with PandaExecutor(exec_side, _executor_cfg(), planner) as ex:
            fake.announce_to(ex)
            t0 = time.monotonic()
            with pytest.raises(DriverTimeout) as info:
                ex.execute(PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(0.4, 0.1, 0.025)), index=2)
            waited = time.monotonic() - t0
            err = info.value
            assert err.action == 2 and err.waypoint == PRE_GRASP and err.robot == "panda"
            assert "not answered" in str(err) and "'pre_grasp'" in str(err)
            assert waited < 0.5 + 2.0
            assert ex.stopped
            # Nothing moves after the stop but the one command holding the last measured posture.
            time.sleep(0.2)
            assert len(fake.received) == 12
            hold = fake.received[-1]
            assert hold.positions == pytest.approx(fake.received[9].positions) and hold.velocities == [0.0] * 7
            with pytest.raises(ExecutorStopped):
                ex.hold(0.1)
            assert len(fake.received) == 12
    finally:
        fake.close()


def test_a_gripper_that_never_completes_times_out(bus, planner):
    driver_side, exec_side = bus
    fake = EchoDriver(driver_side, answer=10_000)
    try:
        with PandaExecutor(exec_side, _executor_cfg(gripper_timeout_s=0.3), planner) as ex:
            fake.announce_to(ex)
            with pytest.raises(DriverTimeout) as info:
                ex.execute(PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(0.4, 0.1, 0.025)), index=0)
            assert info.value.waypoint == OPEN and "gripper command" in str(info.value)
            assert fake.gripper_commands == 1
    finally:
        fake.close()


def test_no_driver_at_all_is_a_timeout(bus, planner):
    _, exec_side = bus
    with PandaExecutor(exec_side, _executor_cfg(), planner) as ex:
        with pytest.raises(DriverTimeout, match="is the driver running"):
            ex.wait_for_driver(timeout_s=0.3)


def test_state_of_another_executor_is_not_an_answer():
    """States echo the command's source: a restarted executor never takes an old echo for its own."""
    st = JointState(robot="panda", seq=5, names=ARM, positions=HOME, velocities=[0.0] * 7,
                    command_source="exec-old", command_seq=10_000)
    ex = PandaExecutor.__new__(PandaExecutor)
    ex.source = "exec-new"
    assert not ex._answers(st, 1)
    ex.source = "exec-old"
    assert ex._answers(st, 10_000) and not ex._answers(st, 10_001)


def test_message_validation():
    with pytest.raises(BadMessage, match="positions"):
        JointState.decode(b'{"robot":"panda","seq":1,"names":["a"],"positions":[1.0,2.0],"velocities":[0.0]}')
    with pytest.raises(BadMessage, match="robot"):
        GripperState.decode(b'{"robot":"pan/da","seq":1,"width":0.01,"moving":false,"grasped":false}')
    with pytest.raises(BadMessage):
        JointCommand.decode(b'{"robot":"panda","source":"s","seq":1,"positions":[1e999],"velocities":[0.0],"duration_s":0.02}')


def test_realtime_pacing_follows_the_wall_clock(bus, planner):
    driver_side, exec_side = bus
    cfg = _executor_cfg(pacing="realtime")
    with SimPandaDriver(SimDriverConfig()) as driver, PandaExecutor(exec_side, cfg, planner) as ex:
        driver.serve(driver_side)
        ex.wait_for_driver()
        goal = np.array(HOME) + np.array([0.0, 0.05, 0.0, -0.05, 0.0, 0.0, 0.0])
        plan = planner.plan_joints(goal, ex.current_q())
        rep = ex.run(plan)
        assert rep.wall_s >= plan.duration_s - 2 * cfg.planner.motion.dt
        assert rep.tracking_error.max() < 0.02
        ex.hold(0.1)
        assert ex.current_q() == pytest.approx(goal, abs=2e-3)


def test_the_simulated_driver_runs_as_its_own_process(bus, bus_endpoint, planner):
    """`python -m workers.panda.sim_driver` on the bus: a driver like any other, ended by SIGTERM."""
    import subprocess
    import sys

    _, exec_side = bus
    proc = subprocess.Popen([sys.executable, "-m", "workers.panda.sim_driver", "--connect", bus_endpoint, "--wait", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with PandaExecutor(exec_side, _executor_cfg(connect_timeout_s=8.0), planner) as ex:
            ex.wait_for_driver()
            rep = ex.hold(0.1)
            assert len(rep.measured) == 5 and np.all(np.diff(rep.sim_times) > 0)
        proc.terminate()
        assert proc.wait(timeout=5.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

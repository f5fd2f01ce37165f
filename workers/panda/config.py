"""Typed configs of the Panda executor and its simulated driver: the single source of defaults.

Frames: the *task frame* is the simulated tasks' world (z up, the table top at z = 0, metres);
the *base frame* is the Panda's ``panda_link0``. ``BaseCalibration`` says where the base sits in
the task frame. Everything the executor plans is planned in the base frame; everything a policy
says is in the task frame.

The models are frozen and reject unknown keys, so a YAML block that names a field wrongly fails
loudly instead of silently falling back to a default.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]
Joints7 = tuple[float, float, float, float, float, float, float]

#: The SRDF's "default" group state of example-robot-data's Panda: elbow up, hand pointing down.
SRDF_HOME: Joints7 = (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PandaModelConfig(_Frozen):
    """Which robot description, which frames and joints, and how much of its limits we use."""

    urdf: str | None = Field(
        None, description="path of a Panda URDF; default: example-robot-data's, with its meshes resolved"
    )
    tcp_frame: str = Field("panda_hand_tcp", description="the frame the IK places (between the fingertips)")
    arm_joints: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
    finger_joints: tuple[str, str] = ("panda_finger_joint1", "panda_finger_joint2")
    home: Joints7 = Field(SRDF_HOME, description="rad, the rest posture (IK posture bias, sim start)")
    joint_limit_margin: float = Field(
        0.05, ge=0, lt=0.5, description="rad kept free at each end of every arm joint's range"
    )
    velocity_scale: float = Field(
        0.5, gt=0, le=1, description="fraction of the URDF's joint velocity limits the planner may use"
    )
    max_gripper_width: float = Field(0.08, gt=0, description="m between the fingertips when fully open")

    @model_validator(mode="after")
    def _seven(self) -> PandaModelConfig:
        if len(self.arm_joints) != len(self.home):
            raise ValueError(f"{len(self.arm_joints)} arm joints but {len(self.home)} home values")
        return self


class BaseCalibration(_Frozen):
    """Pose of the robot base in the task frame: a translation and a yaw about z."""

    position: Vec3 = Field((0.0, 0.0, 0.0), description="m, panda_link0 in the task frame")
    yaw_deg: float = Field(0.0, description="deg, rotation about z; 0 faces the task frame's +x")

    @classmethod
    def from_robot_base(cls, robot_base) -> BaseCalibration:
        """From a task's ``RobotBaseConfig`` (``workers.sim.config``), so deploy and sim agree."""
        return cls(position=tuple(robot_base.position), yaw_deg=robot_base.yaw_deg)

    @property
    def yaw(self) -> float:
        return math.radians(self.yaw_deg)


class IKConfig(_Frozen):
    """placo's solver settings and what counts as having reached a pose."""

    position_tolerance: float = Field(1e-3, gt=0, description="m, at a waypoint")
    orientation_tolerance_deg: float = Field(1.0, gt=0, description="deg, at a waypoint")
    path_position_tolerance: float = Field(
        5e-3, gt=0, description="m, largest deviation from the straight line between waypoints"
    )
    path_orientation_tolerance_deg: float = Field(3.0, gt=0, description="deg, along the way")
    max_iterations: int = Field(100, ge=1, description="solver steps of a standalone pose solve")
    iterations_per_tick: int = Field(
        2, ge=1, description="solver steps per control tick; each is velocity-limited to its share of the tick"
    )
    settle_ticks_max: int = Field(
        25, ge=0, description="extra ticks a waypoint may hold still to converge before it counts as unreachable"
    )
    position_weight: float = Field(1.0, gt=0, description="frame task weight on position (per metre)")
    orientation_weight: float = Field(1.0, gt=0, description="frame task weight on orientation (per radian)")
    posture_weight: float = Field(
        1e-6, ge=0, description="pull of the redundant degree of freedom towards the home posture; "
        "1e-4 already costs 0.6 mm of reach"
    )
    regularization: float = Field(1e-6, ge=0, description="damping on joint steps")
    static_step_s: float = Field(
        0.3, gt=0, description="s: each step of a standalone pose solve moves a joint at most its velocity limit times "
        "this; unbounded steps wander into folded postures and miss poses near the base"
    )


class MotionConfig(_Frozen):
    """How fast the TCP moves between waypoints, and how often commands go out."""

    control_rate_hz: float = Field(50.0, gt=0, le=1000, description="joint commands per second")
    transit_speed: float = Field(0.25, gt=0, description="m/s, free moves high above the table")
    approach_speed: float = Field(0.12, gt=0, description="m/s, descents and lifts near the objects")
    linear_accel: float = Field(0.5, gt=0, description="m/s², trapezoidal profile of every move")
    angular_speed: float = Field(1.0, gt=0, description="rad/s, TCP rotation")
    angular_accel: float = Field(2.0, gt=0, description="rad/s²")
    joint_accel: float = Field(3.0, gt=0, description="rad/s², joint-space moves (e.g. home)")
    slowdowns: int = Field(
        3, ge=0, description="a move the joint velocity limits cannot follow is retried this many times, each at half the speed"
    )

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate_hz


class GraspConfig(_Frozen):
    """The waypoints of one pick-and-place and the gripper's part in it."""

    clearance: float = Field(
        0.1, gt=0, description="m, pre-grasp, lift, carry and retreat happen this far above the higher of pick and place"
    )
    min_safe_z: float = Field(0.12, ge=0, description="m in the task frame, the carry height is never below this")
    min_tcp_z: float = Field(
        0.01, description="m in the task frame: a pick or place below this is raised to it (the fingertips would hit the table)"
    )
    tcp_z_offset: float = Field(0.0, description="m added to pick and place z (where the TCP sits relative to the point)")
    place_not_below_pick: bool = Field(
        True, description="a place lower than its pick is raised to the pick's height: what the gripper holds then "
                          "sits down where it rested before, instead of being pushed (with the arm) into the table. "
                          "The pickers' simulation lets contacts push a box back up; a policy trained there places at "
                          "its action space's floor, which stalls the arm")
    yaw_candidates_deg: tuple[float, ...] = Field(
        (0.0, 90.0, -90.0, 180.0),
        min_length=1,
        description="deg, top-down grasp yaws in the task frame to choose from (cube faces are 90° apart)",
    )
    open_width: float = Field(0.08, gt=0, description="m, before a grasp and at release")
    grasp_force: float = Field(20.0, gt=0, description="N, per finger while grasping")
    gripper_speed: float = Field(0.1, gt=0, description="m/s of the finger width")


class PlannerConfig(_Frozen):
    model: PandaModelConfig = PandaModelConfig()
    calibration: BaseCalibration = BaseCalibration()
    ik: IKConfig = IKConfig()
    motion: MotionConfig = MotionConfig()
    grasp: GraspConfig = GraspConfig()


class DriverLinkConfig(_Frozen):
    """The executor's side of the bus: which robot, and when a silent driver counts as gone."""

    robot: str = Field("panda", pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    prefix: str = "mail"
    connect_timeout_s: float = Field(5.0, gt=0, description="s to wait for the driver's first joint state")
    state_timeout_s: float = Field(
        0.5, gt=0, description="s: a command not answered (lockstep) or no fresh state (realtime) within this stops the executor"
    )
    gripper_timeout_s: float = Field(5.0, gt=0, description="s for a gripper command to complete")
    pacing: Literal["lockstep", "realtime"] = Field(
        "lockstep",
        description="lockstep: the next command goes out once the driver answered the last (simulation, "
        "as fast as it steps); realtime: commands go out on the wall clock at the control rate",
    )
    max_tracking_error: float = Field(
        0.1, gt=0, description="rad, a joint further than this from its command stops the executor"
    )


class ExecutorConfig(_Frozen):
    planner: PlannerConfig = PlannerConfig()
    link: DriverLinkConfig = DriverLinkConfig()


class SimObject(_Frozen):
    """A free box on the table (ThreeBoxes' cubes, or the first-check cube)."""

    name: str = Field("cube", pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    size: Vec3 = Field((0.05, 0.05, 0.05), description="m, full side lengths")
    position: Vec3 = Field((0.5, 0.0, 0.025), description="m, centre in the task frame")
    yaw_deg: float = 0.0
    mass: float = Field(0.1, gt=0)
    friction: float = Field(0.8, ge=0)
    rgba: RGBA = (0.85, 0.2, 0.2, 1.0)


class SimPhysicsConfig(_Frozen):
    timestep: float = Field(0.002, gt=0, description="s; the arm's stiff position servos need a small step")
    integrator: Literal["implicitfast", "implicit", "Euler", "RK4"] = Field(
        "implicitfast", description="implicit in the servos' damping, which explicit Euler would not survive"
    )
    iterations: int = Field(50, ge=1)
    cone: Literal["pyramidal", "elliptic"] = Field("elliptic", description="elliptic friction cones hold a grasp better")
    gravity: Vec3 = (0.0, 0.0, -9.81)


class SimArmConfig(_Frozen):
    """The simulated arm's joint servos (per joint, base to wrist) and the gripper's."""

    kp: Joints7 = Field((4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0), description="N·m/rad")
    kv: Joints7 = Field((450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0), description="N·m·s/rad, on the velocity error")
    armature: float = Field(0.1, ge=0, description="kg·m², reflected rotor inertia of each arm joint")
    gravity_compensation: bool = Field(True, description="the real Panda compensates gravity in its controller")
    finger_kp: float = Field(2000.0, gt=0, description="N/m per finger")
    finger_kv: float = Field(20.0, ge=0, description="N·s/m per finger")
    finger_max_force: float = Field(70.0, gt=0, description="N per finger in a plain move")
    finger_friction: float = Field(1.5, ge=0)
    finger_solref: tuple[float, float] = Field(
        (0.004, 1.0), description="contact solref of the finger pads: MuJoCo's default lets a 20 N pinch sink 3 mm into a "
        "light cube (the time constant must stay >= 2 timesteps)"
    )
    finger_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    gripper_settle_speed: float = Field(0.002, gt=0, description="m/s of the finger width: slower counts as stopped")
    gripper_max_time_s: float = Field(3.0, gt=0, description="s of simulated time a gripper command may take")
    grasp_min_width: float = Field(0.004, ge=0, description="m: fingers that stop wider than this hold something")
    max_command_duration_s: float = Field(0.2, gt=0, description="s, one joint command never advances the sim longer")


class SimDriverConfig(_Frozen):
    """A MuJoCo Panda (same URDF as the planner) on a table with boxes, driven over the bus."""

    robot: str = Field("panda", pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    prefix: str = "mail"
    model: PandaModelConfig = PandaModelConfig()
    calibration: BaseCalibration = BaseCalibration()
    physics: SimPhysicsConfig = SimPhysicsConfig()
    arm: SimArmConfig = SimArmConfig()
    objects: tuple[SimObject, ...] = (SimObject(),)
    table_friction: float = Field(0.8, ge=0)
    table_rgba: RGBA = (0.35, 0.4, 0.45, 1.0)
    initial_gripper_width: float = Field(0.08, ge=0)
    idle_publish_s: float = Field(
        0.05, gt=0, description="s between joint states while no command arrives (the driver's heartbeat)"
    )

"""The deploy stage: the policy drives a Franka Panda, next to the pickers it was trained with.

For each held-out variant the policy acts on the camera image of the robot's world (the training
camera, in a MuJoCo world holding the task's own objects and the Panda); every action goes
through the executor (placo IK, waypoints, a checked joint trajectory) to the simulated driver
over zenoh, on a loopback bus the stage opens for itself. The same variants are rolled out with
the pickers (the training env) and the same policy, so each variant gives a (robot, pickers)
pair of final normalized performances.

Held-out variants as in the evaluate stage: episode j uses variant ``variant_offset + j`` of the
sampler seeded with ``seed``, away from every training variant.

``policy: scripted`` lets the task's one-picker script act instead, on the true state (of the
robot's world for the robot): the reference of what the robot can do without a learned policy.

An unreachable action (``UnreachableError``: nothing was sent) is counted, logged with its
message and skipped: the robot stays where it is and the episode goes on, as when the pickers
grasp nothing. A driver that stops answering or cannot follow ends the episode where it stands
(counted as aborted); the executor is reset for the next one.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from orchestrator.bus.session import free_tcp_endpoint, open_session
from workers.context import StageContext
from workers.models.image_policy import ImagePolicy
from workers.panda.config import (
    BaseCalibration,
    DriverLinkConfig,
    ExecutorConfig,
    GraspConfig,
    IKConfig,
    MotionConfig,
    PandaModelConfig,
    PlannerConfig,
    SimArmConfig,
    SimDriverConfig,
    SimPhysicsConfig,
)
from workers.panda.errors import DriverError, DriverTimeout, UnreachableError
from workers.panda.executor import ExecutionReport, PandaExecutor
from workers.panda.sim_scene import TCP_SITE
from workers.panda.task_world import TaskWorldDriver
from workers.panda.waypoints import PickPlaceAction
from workers.sim import ThreeBoxesConfig, VariantSampler, make_env
from workers.sim.policies import one_picker_policy
from workers.stages.base import Input, Stage, StageConfig
from workers.stages.datagen import EPISODES_FILE, PERF_KEY, log_observation
from workers.stages.envconfig import EnvConfig
from workers.stages.registry import register
from workers.stats import performance_summary
from workers.trajlog import TrajectoryWriter

SOURCE = "deploy"
PICKERS_FILE = "pickers.mcap"
TRAJECTORIES_FILE = "joint_trajectories.npz"
DETAILS_FILE = "deploy.json"
MORPHOLOGY = "franka panda"


class DeployConfig(StageConfig):
    execution_only = frozenset({"device"})

    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task (default: the experiment's env)")
    policy: Literal["learned", "scripted"] = Field(
        "learned", description="learned: the policy input acts on images; scripted: the task's one-picker script acts "
        "on the true state (the robot's reference run; no policy input needed)")
    episodes: int = Field(5, ge=1, description="held-out variants, each run with the robot and with the pickers")
    seed: int = Field(100, description="variant sampler seed (the evaluate stage's first)")
    variant_offset: int = Field(100_000, ge=0, description="episode j uses variant variant_offset + j of the sampler "
                                                           "seeded with seed; keep it above every training index")
    images: bool = Field(True, description="log the camera image of every state")
    snap_picks: bool = Field(
        True, description="the robot picks what the pickers would grasp from the policy's pick point (the nearest box "
        "or particle within their grasp radius), at that object's origin, as the pickers do; on a real robot this is "
        "a perception step that finds the object. False: the TCP goes to the policy's point as it is")
    calibration: BaseCalibration | None = Field(
        None, description="robot base in the task frame; default: ThreeBoxes' robot_base (the cloth tasks have none: "
        "give one, e.g. ClothFold {position: [0, 0.5, 0], yaw_deg: -90})")
    model: PandaModelConfig = PandaModelConfig()
    ik: IKConfig = IKConfig()
    motion: MotionConfig = MotionConfig()
    grasp: GraspConfig = GraspConfig()
    link: DriverLinkConfig = DriverLinkConfig()
    physics: SimPhysicsConfig = SimPhysicsConfig()
    arm: SimArmConfig = SimArmConfig()
    settle_s: float = Field(0.5, ge=0, description="s the arm holds after each action while the world settles")
    home_between_actions: bool = Field(True, description="go home after each action: the camera then sees the "
                                                         "task, not the arm, when the policy looks")
    step_seconds: float = Field(1.0, gt=0, description="log time between states in the MCAP files")
    device: str = Field("cpu", description="torch device the policy runs on")

    @model_validator(mode="after")
    def _has_calibration(self) -> DeployConfig:
        if self.calibration is None and not isinstance(self.env, ThreeBoxesConfig):
            raise ValueError(f"deploy on {self.env.task} needs calibration (where the robot base sits in the task frame)")
        return self

    @property
    def base(self) -> BaseCalibration:
        return self.calibration or BaseCalibration.from_robot_base(self.env.robot_base)

    def executor(self) -> ExecutorConfig:
        planner = PlannerConfig(model=self.model, calibration=self.base, ik=self.ik, motion=self.motion, grasp=self.grasp)
        return ExecutorConfig(planner=planner, link=self.link)

    def driver(self) -> SimDriverConfig:
        return SimDriverConfig(robot=self.link.robot, prefix=self.link.prefix, model=self.model, calibration=self.base,
                               physics=self.physics, arm=self.arm, initial_gripper_width=self.grasp.open_width)


@dataclass
class _EnvView:
    """An env as a scripted policy reads it, at the robot episode's step (the env itself holds the
    robot world's state but has not stepped)."""

    env: Any
    step_count: int = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)


@dataclass
class _Tracking:
    """Commanded vs measured, per control tick, of everything the arm did."""

    joint: list[np.ndarray] = field(default_factory=list)  # rad, per tick the largest joint deviation
    tcp: list[np.ndarray] = field(default_factory=list)  # m, TCP position of command vs measurement (FK)
    rows: list[dict[str, Any]] = field(default_factory=list)

    def add(self, rep: ExecutionReport, kin, episode: int, action: int) -> None:
        if not len(rep.commanded):
            return
        self.joint.append(rep.tracking_error)
        tcp = [np.linalg.norm(kin.fk(c)[:3, 3] - kin.fk(m)[:3, 3]) for c, m in zip(rep.commanded, rep.measured)]
        self.tcp.append(np.array(tcp))
        self.rows.append({"episode": episode, "action": action, "commanded": rep.commanded, "measured": rep.measured,
                          "waypoints": rep.waypoints})

    def summary(self) -> dict[str, Any]:
        if not self.joint:
            return {"joint_rad": None, "tcp_mm": None, "ticks": 0}
        j, t = np.concatenate(self.joint), np.concatenate(self.tcp) * 1e3
        return {"joint_rad": {"mean": float(j.mean()), "p95": float(np.percentile(j, 95)), "max": float(j.max())},
                "tcp_mm": {"mean": float(t.mean()), "p95": float(np.percentile(t, 95)), "max": float(t.max())},
                "ticks": int(j.size)}

    def save(self, path) -> None:
        rows = self.rows
        np.savez_compressed(
            path,
            commanded=np.concatenate([r["commanded"] for r in rows]) if rows else np.empty((0, 7)),
            measured=np.concatenate([r["measured"] for r in rows]) if rows else np.empty((0, 7)),
            episode=np.concatenate([np.full(len(r["commanded"]), r["episode"]) for r in rows]) if rows else np.empty(0, int),
            action=np.concatenate([np.full(len(r["commanded"]), r["action"]) for r in rows]) if rows else np.empty(0, int),
            waypoint=np.array([w for r in rows for w in r["waypoints"]], dtype=str),
        )


@register
class Deploy(Stage):
    """The policy on a simulated Franka Panda, with the pickers' performance on the same variants."""

    kind = "deploy"
    Config = DeployConfig
    inputs = {"policy": Input(default="dmfd", optional=True, doc="a trained one-picker image policy (policy.pt + "
                                                                  "policy.json); not used with policy: scripted")}

    def run(self, ctx: StageContext) -> dict[str, Any]:
        c = self.config
        policy = self._load_policy(ctx) if c.policy == "learned" else None
        variants = [VariantSampler(c.env, c.seed)(c.variant_offset + j) for j in range(c.episodes)]
        pickers = self._with_pickers(ctx, policy, variants)
        t0 = time.monotonic()
        robot, tracking, unreachable = self._with_robot(ctx, policy, variants)
        robot_wall = time.monotonic() - t0
        tracking.save(ctx.output_dir / TRAJECTORIES_FILE)
        pairs = [{"episode": j, "seed": c.seed, "variant_index": v.index, "robot": r["final"], "pickers": p,
                  "unreachable_actions": r["unreachable"], "aborted": r["aborted"]}
                 for j, (v, r, p) in enumerate(zip(variants, robot, pickers))]
        robot_summary = performance_summary([r["final"] for r in robot])
        picker_summary = performance_summary(pickers)
        metrics = {
            "task": c.env.task,
            "policy": c.policy,
            "episodes": c.episodes,
            PERF_KEY: robot_summary,
            "pickers": {PERF_KEY: picker_summary},
            "robot_minus_pickers": robot_summary["mean"] - picker_summary["mean"],
            "per_variant": pairs,
            "tracking_error": tracking.summary(),
            "unreachable_actions": len(unreachable),
            "unreachable": unreachable,
            "actions": sum(r["actions"] for r in robot),
            "aborted_episodes": sum(r["aborted"] is not None for r in robot),
            "robot_sim_s": float(sum(r["sim_s"] for r in robot)),
            "robot_wall_s": robot_wall,
        }
        (ctx.output_dir / DETAILS_FILE).write_text(json.dumps(metrics, indent=1))
        return metrics

    # ------------------------------------------------------------------ policy
    def _load_policy(self, ctx: StageContext) -> ImagePolicy:
        c, cam = self.config, self.config.env.camera
        if not ctx.inputs.get("policy"):
            raise ValueError("deploy with policy: learned needs a policy input (default: the 'dmfd' stage); "
                             "policy: scripted runs the task's one-picker script instead")
        policy = ImagePolicy.load(ctx.input("policy"), device=c.device)
        if policy.num_pickers != 1:
            raise ValueError(f"the Panda has one gripper, but the policy acts for {policy.num_pickers} pickers")
        if policy.config.task and policy.config.task != c.env.task:
            raise ValueError(f"the policy was trained on task {policy.config.task!r}, but deploy's env is {c.env.task!r}")
        if (cam.width, cam.height) != (policy.image_size, policy.image_size):
            raise ValueError(f"the policy takes {policy.image_size}x{policy.image_size} images, but the camera renders "
                             f"{cam.width}x{cam.height}: set env.camera.width/height to {policy.image_size}")
        return policy

    def _env_config(self, render: bool):
        env = self.config.env
        return env.model_copy(update={"camera": env.camera.model_copy(update={"render": render})})

    def _writer(self, ctx: StageContext, name: str, morphology: str) -> TrajectoryWriter:
        c = self.config
        return TrajectoryWriter(ctx.output_dir / name, task=c.env.task, source=SOURCE, step_seconds=c.step_seconds,
                                metadata={"pickers": "1", "horizon": str(c.env.horizon), "kind": self.kind,
                                          "policy": c.policy, "morphology": morphology})

    # ------------------------------------------------------------------ pickers
    def _with_pickers(self, ctx: StageContext, policy: ImagePolicy | None, variants) -> list[float]:
        c = self.config
        finals = []
        with make_env(self._env_config(c.images or policy is not None), 1) as env, \
                self._writer(ctx, PICKERS_FILE, "1 picker") as log:
            for j, variant in enumerate(variants):
                script = one_picker_policy(c.env.task)
                ts = env.reset(variant)
                log.begin_episode(j, num_pickers=1, variant=variant.model_dump(mode="json"), seed=c.seed,
                                  morphology="1 picker")
                log_observation(log, ts.observation)
                for _ in range(c.env.horizon):
                    action = policy.act(ts.observation["image"]) if policy else script(env, None)
                    ts = env.step(action)
                    log.step(action, reward=float(ts.reward), performance=env.performance(),
                             normalized_performance=env.normalized_performance())
                    log_observation(log, ts.observation)
                finals.append(env.normalized_performance())
                log.end_episode(performance=env.performance(), normalized_performance=finals[-1])
                ctx.progress(j + 1, 2 * c.episodes, "episodes")
        return finals

    # ------------------------------------------------------------------ robot
    def _with_robot(self, ctx: StageContext, policy: ImagePolicy | None, variants):
        c = self.config
        endpoint = free_tcp_endpoint()
        tracking = _Tracking()
        unreachable: list[dict[str, Any]] = []
        results = []
        with contextlib.ExitStack() as stack:
            stack.enter_context(open_session("router", listen=[endpoint]))
            driver_side = stack.enter_context(open_session("client", connect=[endpoint], wait_s=5.0))
            executor_side = stack.enter_context(open_session("client", connect=[endpoint], wait_s=5.0))
            world = stack.enter_context(TaskWorldDriver(c.env, c.driver()))
            # The env only mirrors the robot world's state, for the task's metric and scripts.
            mirror = stack.enter_context(make_env(self._env_config(False), 1))
            world.serve(driver_side)
            ex = stack.enter_context(PandaExecutor(executor_side, c.executor()))
            ex.wait_for_driver()
            log = stack.enter_context(self._writer(ctx, EPISODES_FILE, MORPHOLOGY))
            for j, variant in enumerate(variants):
                results.append(self._robot_episode(j, variant, world, ex, mirror, policy, log, tracking, unreachable))
                ctx.progress(c.episodes + j + 1, 2 * c.episodes, "episodes")
        return results, tracking, unreachable

    def _robot_episode(self, j, variant, world: TaskWorldDriver, ex: PandaExecutor, mirror, policy, log, tracking,
                       unreachable) -> dict[str, Any]:
        c = self.config
        cam = c.env.camera
        mirror.reset(variant)
        world.load(mirror)
        ex.reset()
        _await_fresh_state(ex, c.link.connect_timeout_s)
        script = one_picker_policy(c.env.task)
        view = _EnvView(mirror)
        log.begin_episode(j, num_pickers=1, variant=variant.model_dump(mode="json"), seed=c.seed, morphology=MORPHOLOGY)
        image = world.render(cam.width, cam.height) if (c.images or policy) else None
        self._observe(log, world, image)
        actions = skipped = 0
        aborted = None
        sim_start = world.sim_time
        for t in range(c.env.horizon):
            view.step_count = t
            action = policy.act(image) if policy else script(view, None)
            executed = mirror.snap_picks(action) if c.snap_picks else action
            picks, places = mirror.action_space.decode(executed)
            act = PickPlaceAction(pick=tuple(picks[0]), place=tuple(places[0]))
            info: dict[str, Any] = {"pick": act.pick, "place": act.place}
            actions += 1
            try:
                rep = ex.execute(act, index=t)
                tracking.add(rep, ex.planner.kin, j, t)
                info.update(grasped=rep.grasped, yaw_deg=rep.plan.yaw_deg, plan_s=rep.plan.planning_s,
                            motion_s=rep.plan.duration_s, tracking_error_rad=float(rep.tracking_error.max()),
                            notes=rep.plan.notes)
                for extra in ([ex.hold(c.settle_s)] if c.settle_s > 0 else []) + \
                        ([ex.go_home()] if c.home_between_actions else []):
                    tracking.add(extra, ex.planner.kin, j, t)
            except UnreachableError as e:
                skipped += 1
                unreachable.append({"episode": j, "action": t, "waypoint": e.waypoint, "target": e.target,
                                    "error": str(e)})
                info.update(unreachable=str(e))
            except (DriverTimeout, DriverError) as e:
                aborted = str(e)
                info.update(aborted=aborted)
            world.store(mirror)
            ts_perf = mirror.performance()
            image = world.render(cam.width, cam.height) if (c.images or policy) else None
            log.step(action, reward=ts_perf, performance=ts_perf, normalized_performance=mirror.normalized_performance(),
                     info=info)
            self._observe(log, world, image)
            if aborted:
                break
        final = mirror.normalized_performance()
        log.end_episode(performance=mirror.performance(), normalized_performance=final)
        return {"final": final, "actions": actions, "unreachable": skipped, "aborted": aborted,
                "sim_s": world.sim_time - sim_start}

    def _observe(self, log: TrajectoryWriter, world: TaskWorldDriver, image) -> None:
        objects = world.objects()
        boxes = self.config.env.task == "three_boxes"
        transforms = world.link_transforms()
        tcp = next(xyz for _, child, xyz, _ in transforms if child == TCP_SITE)
        log.observe(particles=objects, image=image if self.config.images else None, pickers=tcp[None],
                    objects=np.array([list(p.position) + list(p.quaternion[1:]) + [p.quaternion[0]]
                                      for p in world.object_poses()]) if boxes else None,
                    transforms=transforms)


def _await_fresh_state(ex: PandaExecutor, timeout_s: float) -> None:
    """Wait for a joint state sent after now: a reset world must be what the next plan starts from."""
    since = time.time()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = ex.joint_state
        if st is not None and st.stamp > since:
            return
        time.sleep(0.005)
    raise DriverTimeout(f"no joint state after the world's reset within {timeout_s:g} s", robot=ex.keys.robot)

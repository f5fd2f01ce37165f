"""Pick-and-place planning: the waypoints, the limits of the trajectory, the errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workers.panda.config import BaseCalibration, MotionConfig, PlannerConfig
from workers.panda.errors import UnreachableError
from workers.panda.frames import pose_error, task_to_base, top_down, transform
from workers.panda.planner import ActionPlanner
from workers.panda.trajectory import ArmMotion, GripperMotion, trapezoid_progress
from workers.panda.waypoints import (
    CARRY,
    CLOSE,
    DESCEND_PICK,
    DESCEND_PLACE,
    LIFT,
    OPEN,
    PRE_GRASP,
    RELEASE,
    RETREAT,
    PickPlaceAction,
    yaw_preference,
)

ORDER = [PRE_GRASP, OPEN, DESCEND_PICK, CLOSE, LIFT, CARRY, DESCEND_PLACE, RELEASE, RETREAT]


def _random_actions(n: int, seed: int) -> list[PickPlaceAction]:
    """Actions over ThreeBoxes' action bounds (task frame = base frame by default)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([0.3, -0.15, 0.0]), np.array([0.75, 0.15, 0.2])
    return [PickPlaceAction(pick=tuple(rng.uniform(lo, hi)), place=tuple(rng.uniform(lo, hi))) for _ in range(n)]


def test_waypoints_in_order_reached_within_tolerance(planner):
    action = PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(0.36, 0.05, 0.025))
    plan = planner.plan(action, planner.home, index=4)
    assert [s.waypoint for s in plan.steps] == ORDER
    grips = {s.waypoint: s for s in plan.steps if isinstance(s, GripperMotion)}
    assert grips[CLOSE].mode == "grasp" and grips[OPEN].width == grips[RELEASE].width == pytest.approx(0.08)
    g = planner.cfg.grasp
    safe_z = max(action.pick[2], action.place[2]) + g.clearance
    expected = {
        PRE_GRASP: (0.5, 0.0, max(safe_z, g.min_safe_z)),
        DESCEND_PICK: action.pick,
        LIFT: (0.5, 0.0, max(safe_z, g.min_safe_z)),
        CARRY: (0.36, 0.05, max(safe_z, g.min_safe_z)),
        DESCEND_PLACE: action.place,
        RETREAT: (0.36, 0.05, max(safe_z, g.min_safe_z)),
    }
    for s in plan.steps:
        if isinstance(s, ArmMotion):
            T = planner.tcp_in_task(s.q[-1])
            target = transform(top_down(math.radians(plan.yaw_deg)), expected[s.waypoint])
            p, o = pose_error(T, target)
            assert p <= 1e-3 and o <= 1.0, (s.waypoint, p, o)
            assert s.path_deviation <= planner.cfg.ik.path_position_tolerance
    assert plan.q_end == pytest.approx(plan.steps[-1].q[-1])


def test_trajectory_respects_joint_and_velocity_limits(planner):
    limits = planner.kin.limits
    dt = planner.cfg.motion.dt
    q = planner.home
    for i, action in enumerate(_random_actions(4, seed=11)):
        plan = planner.plan(action, q, index=i)
        samples = np.vstack([plan.q_start[None, :], plan.joint_samples()])
        assert np.all(samples >= limits.lower - 1e-6) and np.all(samples <= limits.upper + 1e-6)
        assert np.all(samples >= limits.urdf_lower) and np.all(samples <= limits.urdf_upper)
        speed = np.abs(np.diff(samples, axis=0)) / dt
        assert np.all(speed <= limits.velocity * (1 + 1e-6)), speed.max(axis=0) / limits.velocity
        assert np.all(limits.velocity <= limits.urdf_velocity * planner.cfg.model.velocity_scale + 1e-12)
        assert plan.velocity_ratio <= 1 + 1e-6
        q = plan.q_end


def test_trajectory_is_sampled_at_the_control_rate(kin):
    cfg = PlannerConfig(motion=MotionConfig(control_rate_hz=100.0))
    fast = ActionPlanner(cfg, kinematics=kin)
    plan = fast.plan(PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(0.6, 0.0, 0.025)), fast.home)
    arms = [s for s in plan.steps if isinstance(s, ArmMotion)]
    assert all(s.dt == pytest.approx(0.01) for s in arms)
    # Rest to rest: the first and last ticks of every move are slow, the middle ones faster.
    for s in arms:
        v = np.linalg.norm(np.diff(np.vstack([s.q[:1], s.q]), axis=0), axis=1)
        assert v[len(v) // 2] >= v[-1]


def test_speed_profile_is_rest_to_rest_and_bounded():
    t = np.linspace(0.0, 2.0, 2001)
    s = trapezoid_progress(t, 2.0)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0)
    v = np.diff(s) / np.diff(t)
    assert np.all(v >= -1e-12)
    assert v.max() == pytest.approx(4.0 / 3.0 / 2.0, rel=1e-2)  # peak = 4/3 of the mean speed


def test_unreachable_action_names_the_action_and_the_waypoint(planner):
    action = PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(1.1, 0.0, 0.025))
    with pytest.raises(UnreachableError) as info:
        planner.plan(action, planner.home, index=3)
    err = info.value
    assert err.action == 3
    assert err.waypoint == CARRY  # the first waypoint over the far place point
    assert "action 3" in str(err) and "'carry'" in str(err) and "not reachable" in str(err)
    assert err.target == pytest.approx((1.1, 0.0, 0.125))
    assert "grasp yaws tried" in str(err)


def test_unreachable_pick_is_caught_before_any_motion(planner):
    with pytest.raises(UnreachableError) as info:
        planner.plan(PickPlaceAction(pick=(0.05, 0.0, 0.02), place=(0.5, 0.0, 0.02)), planner.home, index=0)
    assert info.value.waypoint in (PRE_GRASP, DESCEND_PICK)


def test_pick_below_the_table_is_raised_and_noted(planner):
    plan = planner.plan(PickPlaceAction(pick=(0.5, 0.0, -0.02), place=(0.5, 0.1, 0.025)), planner.home)
    descend = next(s for s in plan.steps if s.waypoint == DESCEND_PICK)
    assert planner.tcp_in_task(descend.q[-1])[2, 3] == pytest.approx(planner.cfg.grasp.min_tcp_z, abs=1e-3)
    assert any("raised" in n for n in plan.notes)


def test_a_place_below_its_pick_sets_the_object_down_at_the_pick_height(planner, kin):
    action = PickPlaceAction(pick=(0.5, 0.0, 0.025), place=(0.5, 0.1, 0.003))
    for raised, expected_z in ((True, 0.025), (False, planner.cfg.grasp.min_tcp_z)):
        cfg = planner.cfg.model_copy(update={"grasp": planner.cfg.grasp.model_copy(update={"place_not_below_pick": raised})})
        plan = ActionPlanner(cfg, kinematics=kin).plan(action, planner.home)
        descend = next(s for s in plan.steps if s.waypoint == DESCEND_PLACE)
        assert planner.tcp_in_task(descend.q[-1])[2, 3] == pytest.approx(expected_z, abs=1e-3)
        assert any("pick's" in n for n in plan.notes) == raised


def test_calibration_moves_the_plan_with_the_base(kin):
    """A base 0.2 m along task +y, turned 90°: task points map through it onto the same reach."""
    cal = BaseCalibration(position=(0.0, 0.2, 0.0), yaw_deg=90.0)
    turned = ActionPlanner(PlannerConfig(calibration=cal), kinematics=kin)
    action = PickPlaceAction(pick=(0.0, 0.7, 0.025), place=(0.1, 0.6, 0.025))
    plan = turned.plan(action, turned.home)
    descend = next(s for s in plan.steps if s.waypoint == DESCEND_PICK)
    T_task = turned.tcp_in_task(descend.q[-1])
    assert T_task[:3, 3] == pytest.approx(action.pick, abs=1e-3)
    assert T_task[2, 2] == pytest.approx(-1.0, abs=1e-3)
    # In the base frame, the pick is 0.5 m straight ahead.
    assert (task_to_base(cal) @ T_task)[:3, 3] == pytest.approx((0.5, 0.0, 0.025), abs=1e-3)


def test_yaw_preference_follows_the_bearing_from_the_base():
    from workers.panda.config import GraspConfig

    g = GraspConfig()
    ahead = yaw_preference(PickPlaceAction(pick=(0.5, 0.0, 0.0), place=(0.6, 0.0, 0.0)), BaseCalibration(), g)
    assert math.degrees(ahead[0]) == pytest.approx(0.0)
    assert math.degrees(ahead[-1]) == pytest.approx(180.0)
    side = yaw_preference(PickPlaceAction(pick=(0.1, 0.5, 0.0), place=(0.0, 0.6, 0.0)), BaseCalibration(), g)
    assert math.degrees(side[0]) == pytest.approx(90.0)


def test_joint_move_home_respects_limits(planner):
    start = planner.home + np.array([0.5, 0.2, -0.3, 0.3, 0.2, -0.2, 0.6])
    plan = planner.plan_joints(planner.home, start)
    samples = np.vstack([start[None, :], plan.joint_samples()])
    assert samples[-1] == pytest.approx(planner.home)
    speed = np.abs(np.diff(samples, axis=0)) / planner.cfg.motion.dt
    assert np.all(speed <= planner.kin.limits.velocity * (1 + 1e-6))


def test_action_from_array():
    a = PickPlaceAction.from_array([0.5, 0.0, 0.02, 0.4, 0.1, 0.03])
    assert a.pick == (0.5, 0.0, 0.02) and a.place == (0.4, 0.1, 0.03)
    with pytest.raises(ValueError):
        PickPlaceAction.from_array([0.5, 0.0, 0.02])
    with pytest.raises(ValueError):
        PickPlaceAction(pick=(math.nan, 0.0, 0.0), place=(0.0, 0.0, 0.0))

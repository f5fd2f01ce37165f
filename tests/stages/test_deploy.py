"""The deploy stage for real: MuJoCo worlds with the Panda, the executor and the simulated driver
on a zenoh bus on loopback, placo planning, MCAP files on disk. Nothing is mocked."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from workers.context import StageContext
from workers.models.image_policy import ImagePolicy, PolicyConfig, atanh
from workers.sim import ThreeBoxesConfig, default_task_config, make_env
from workers.sim.variants import VariantSampler
from workers.stages import registry
from workers.stages.datagen import EPISODES_FILE
from workers.stages.deploy import PICKERS_FILE, TRAJECTORIES_FILE, Deploy, DeployConfig
from workers.trajlog import TrajectoryReader

import workers.stages.builtin  # noqa: F401

#: ClothFold's cloth lies around the task-frame origin: the base sits behind it, facing it.
CLOTH_BASE = {"position": (0.0, 0.5, 0.0), "yaw_deg": -90.0}


def deploy(tmp_path: Path, policy_dir: Path | None = None, **config) -> tuple[Path, dict]:
    cfg = DeployConfig(**config)
    out = tmp_path / "deploy"
    out.mkdir()
    ctx = StageContext(config=cfg, seed=0, run_id="r", stage="deploy", job_id="j", output_dir=out,
                       inputs={"policy": [policy_dir]} if policy_dir else {}, input_metrics={})
    return out, Deploy(cfg).run(ctx)


@pytest.fixture(scope="module")
def scripted_boxes(tmp_path_factory) -> tuple[Path, dict]:
    return deploy(tmp_path_factory.mktemp("boxes"), env=ThreeBoxesConfig(), policy="scripted", episodes=3, images=False)


def test_the_panda_does_three_boxes_as_well_as_the_pickers(scripted_boxes):
    _, m = scripted_boxes
    robot, pickers = m["normalized_performance"], m["pickers"]["normalized_performance"]
    print(f"\nThreeBoxes scripted: robot {robot['mean']:.3f} vs pickers {pickers['mean']:.3f} "
          f"(n={robot['n']}), tracking {m['tracking_error']}, robot {m['robot_wall_s']:.1f} s wall")
    assert robot["n"] == pickers["n"] == 3
    assert pickers["mean"] > 0.9  # the script works: the comparison means something
    assert abs(robot["mean"] - pickers["mean"]) <= 0.1 * abs(pickers["mean"])
    for pair in m["per_variant"]:
        assert abs(pair["robot"] - pair["pickers"]) <= 0.1, pair
    assert [p["variant_index"] for p in m["per_variant"]] == [100_000, 100_001, 100_002]
    assert m["unreachable_actions"] == 0 and m["aborted_episodes"] == 0
    assert m["actions"] == 3 * 3
    assert m["tracking_error"]["joint_rad"]["max"] < 0.05
    assert m["tracking_error"]["tcp_mm"]["mean"] < 2.0


def test_the_log_holds_the_robot_episodes_and_their_performance(scripted_boxes):
    out, m = scripted_boxes
    with TrajectoryReader(out / EPISODES_FILE) as r:
        assert r.metadata["source"] == "deploy" and r.metadata["morphology"] == "franka panda"
        episodes = list(r.episodes(include_incomplete=False))
    assert [e.final_normalized_performance for e in episodes] == pytest.approx([p["robot"] for p in m["per_variant"]])
    assert episodes[0].images is None  # images: false
    with TrajectoryReader(out / PICKERS_FILE) as r:
        pickers = [e.final_normalized_performance for e in r.episodes(include_incomplete=False)]
    assert pickers == pytest.approx([p["pickers"] for p in m["per_variant"]])
    traj = np.load(out / TRAJECTORIES_FILE)
    assert traj["commanded"].shape == traj["measured"].shape == (m["tracking_error"]["ticks"], 7)
    assert set(traj["episode"]) == {0, 1, 2}


def test_an_untrained_policy_acts_from_the_robot_world_images(tmp_path):
    policy_dir = tmp_path / "policy"
    ImagePolicy.untrained(PolicyConfig(num_pickers=1, image_size=32, task="three_boxes"), seed=5).save(policy_dir)
    out, m = deploy(tmp_path, policy_dir, env=ThreeBoxesConfig(), episodes=1)
    for key in ("normalized_performance", "pickers", "per_variant", "tracking_error", "unreachable_actions",
                "unreachable", "actions", "aborted_episodes", "robot_minus_pickers"):
        assert key in m, key
    assert set(m["normalized_performance"]) == {"mean", "std", "median", "p25", "p75", "n"}
    assert math.isfinite(m["normalized_performance"]["mean"]) and math.isfinite(m["pickers"]["normalized_performance"]["mean"])
    assert m["actions"] == 3
    for u in m["unreachable"]:
        assert f"action {u['action']}" in u["error"] and f"waypoint {u['waypoint']!r}" in u["error"]
    with TrajectoryReader(out / EPISODES_FILE) as r:
        (ep,) = list(r.episodes(include_incomplete=False))
    horizon = 3
    assert ep.images.shape == (horizon + 1, 32, 32, 3) and ep.images.std() > 0
    assert ep.objects.shape == (horizon + 1, 3, 3) and ep.pickers.shape == (horizon + 1, 1, 3)
    assert ep.actions.shape == (horizon, 6) and np.all(np.abs(ep.actions) <= 1)
    assert len(ep.transforms) == horizon + 1
    frames = {child: xyz for _, child, xyz, _ in ep.transforms[0]}
    assert {"panda_link0", "panda_link7", "panda_hand", "panda_leftfinger", "tcp"} <= set(frames)
    assert frames["panda_link0"] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # ThreeBoxes' robot base
    # At home the TCP hangs above the table, where the logged picker position says it is.
    assert frames["tcp"][2] > 0.3 and ep.pickers[0, 0] == pytest.approx(frames["tcp"], abs=1e-6)


def constant_policy(directory: Path, action: np.ndarray) -> Path:
    """A real image policy whose output layer ignores the image and always says ``action``."""
    policy = ImagePolicy.untrained(PolicyConfig(num_pickers=1, image_size=32, task="three_boxes"), seed=0)
    out = policy.actor.trunk[-1]
    with torch.no_grad():
        out.weight.zero_()
        out.bias.copy_(atanh(torch.as_tensor(action, dtype=torch.float32)))
    policy.save(directory)
    return directory


@pytest.mark.parametrize("snap", [True, False])
def test_the_robot_picks_what_the_pickers_would_grasp(tmp_path, snap):
    """A pick 3 cm beside a box: the pickers grasp the box at its centre, and so does the robot
    with snap_picks; without, the TCP goes to the policy's point."""
    cfg = ThreeBoxesConfig(camera={"render": False})
    variant = VariantSampler(cfg, 100)(100_000)  # deploy's first variant (its default seed and offset)
    with make_env(cfg, 1) as env:
        box = env.reset(variant).observation["particles"][0]
        pick = box + np.array([0.03, 0.0, 0.0])
        goal = np.array([0.5, 0.0, box[2]])  # free space between the other two boxes
        action = env.action_space.encode(pick[None], goal[None])
    _, m = deploy(tmp_path, constant_policy(tmp_path / "policy", action), env=ThreeBoxesConfig(), episodes=1,
                  images=False, snap_picks=snap)
    with TrajectoryReader(tmp_path / "deploy" / EPISODES_FILE) as r:
        (ep,) = list(r.episodes(include_incomplete=False))
    assert ep.objects[0][0] == pytest.approx(box, abs=1e-6)
    assert ep.infos[0]["pick"] == pytest.approx(box if snap else pick, abs=1e-5)
    if snap:  # grasped at its centre and carried: the box sits where the policy placed it
        assert ep.infos[0]["grasped"] and np.linalg.norm(ep.objects[1][0, :2] - goal[:2]) < 0.01


def test_unreachable_actions_are_counted_named_and_skipped(tmp_path):
    """The base pulled 35 cm back: the far boxes and goals lie beyond the arm's reach."""
    _, m = deploy(tmp_path, env=ThreeBoxesConfig(), policy="scripted", episodes=1, images=False,
                  calibration={"position": (-0.35, 0.0, 0.0)})
    assert m["unreachable_actions"] >= 1
    assert m["actions"] == 3  # the episode went on
    assert m["per_variant"][0]["unreachable_actions"] == m["unreachable_actions"]
    for u in m["unreachable"]:
        assert u["episode"] == 0 and u["waypoint"]
        assert f"action {u['action']}, waypoint {u['waypoint']!r}" in u["error"] and "not reachable" in u["error"]
    assert math.isfinite(m["normalized_performance"]["mean"])


def test_the_panda_folds_the_cloth(tmp_path):
    # The one-picker script lets go at the teacher's place height here. Let go 6 cm up (its
    # default), the cloth needs more than this test's short hold to land, and over 4 variants the
    # Panda folded to 0.32-0.43 after 1.5 s holds against the pickers' 0.55-0.66; at the teacher's
    # height 0.57, 0.66, -0.07 and 0.65 after 0.3 s.
    env = default_task_config("cloth_fold", cloth={"resolution": 16}, one_picker_place_raise=0.0)
    _, m = deploy(tmp_path, env=env, policy="scripted", episodes=1, images=False, calibration=CLOTH_BASE,
                  home_between_actions=False, settle_s=0.3)
    robot, pickers = m["normalized_performance"]["mean"], m["pickers"]["normalized_performance"]["mean"]
    print(f"\nClothFold 16x16 scripted: robot {robot:.3f} vs pickers {pickers:.3f}, unreachable "
          f"{m['unreachable_actions']} of {m['actions']}, tracking {m['tracking_error']}, "
          f"robot {m['robot_sim_s']:.1f} s simulated in {m['robot_wall_s']:.1f} s")
    assert math.isfinite(robot)
    assert m["aborted_episodes"] == 0 and m["actions"] == 3
    # Both really folded the cloth, not just left it alone. How close the two come is pinned on
    # the boxes: one cloth episode cannot (a millimetre moves a fold by several, see
    # workers.sim.sensitivity, and one of this variant's three actions lies beyond the arm's reach).
    assert robot > 0.3 and pickers > 0.3


def test_config_errors_are_clear(tmp_path):
    assert registry.get("deploy") is Deploy
    with pytest.raises(ValidationError, match="needs calibration"):
        DeployConfig(env=default_task_config("cloth_fold"))
    with pytest.raises(ValidationError):
        DeployConfig(motion={"transit_sped": 1.0})
    with pytest.raises(ValueError, match="needs a policy input"):
        deploy(tmp_path, env=ThreeBoxesConfig(), episodes=1)

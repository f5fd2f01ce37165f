"""The scripted teachers reach their thresholds at small resolution; the one-picker demos and
random actions do what they should."""

import mujoco
import numpy as np
import pytest

from workers.sim.physics import edge_strain
from workers.sim.policies import TEACHER_PICKERS, one_picker_policy, random_action, run_episode, teacher_policy

# (task, cloth resolution, minimum mean normalized performance) — ClothFold needs 12×12: on a
# 10×10 grid the crease alone keeps the halves a particle spacing (4.4 cm) apart (p̂ ≈ 0.69).
TEACHERS = [("cloth_fold", 12, 0.7), ("dry_cloth", 10, 0.7), ("three_boxes", None, 0.95)]


@pytest.mark.parametrize("task,resolution,threshold", TEACHERS)
def test_teacher_reaches_threshold(make_small_env, task, resolution, threshold):
    extra = {} if resolution is None else {"cloth": {"resolution": resolution}}
    env = make_small_env(task, num_pickers=TEACHER_PICKERS[task], horizon=1, **extra)
    scores = [run_episode(env, teacher_policy(task), env.sampler(i), None).final_normalized for i in range(3)]
    assert np.mean(scores) >= threshold, scores


def test_dry_cloth_teacher_hangs_without_passing_through(make_small_env):
    env = make_small_env("dry_cloth", num_pickers=2, horizon=1)
    run_episode(env, teacher_policy("dry_cloth"), env.sampler(0), None)
    p = env.physics.particles()
    pl, c = env.task.cfg.plank, env.task.cfg.cloth
    axis_z = pl.top - pl.thickness / 2
    dist = np.hypot(p[:, 0] - pl.x, p[:, 2] - axis_z)
    assert dist.min() > pl.thickness / 2 + c.particle_radius * 0.5  # no particle inside the rail
    assert env.task.on_plank(env.physics)
    assert np.mean(p[:, 2] > 0.05) > 0.9  # off the ground: it hangs


@pytest.mark.parametrize("task", ["cloth_fold", "dry_cloth"])
def test_cloth_stays_in_one_piece(make_small_env, task):
    """No explosion, and bounded edge stretch: small on average while carried, none at rest."""
    env = make_small_env(task, num_pickers=2, horizon=1)
    mean_strain = []

    def watch(physics):
        mujoco.mj_forward(physics.m, physics.d)
        mean_strain.append(np.abs(edge_strain(physics)).mean())

    env.task.pick_and_place.on_step = watch
    run_episode(env, teacher_policy(task), env.sampler(0), None)
    p = env.physics.particles()
    assert np.all(np.isfinite(p)) and np.all(np.abs(p[:, :2]) < 1.0) and np.all((p[:, 2] > -1e-3) & (p[:, 2] < 0.7))
    assert max(mean_strain) < 0.1
    assert np.abs(edge_strain(env.physics)).max() < 0.1


def test_a_finer_cloth_hangs_in_one_piece_with_its_derived_edges_and_tears_with_the_16x16_ones(make_small_env):
    """24x24, finer than the grid the physics was tuned on. With the edges' time constant (and
    step) of 16x16 the edges by the carried corners give way and the cloth falls off the rail."""

    def hang(cloth: dict, physics: dict):
        env = make_small_env("dry_cloth", num_pickers=2, horizon=1, cloth={"resolution": 24, **cloth}, physics=physics)
        mean_strain = []

        def watch(ph):
            mujoco.mj_forward(ph.m, ph.d)
            mean_strain.append(np.abs(edge_strain(ph)).mean())

        env.task.pick_and_place.on_step = watch
        return run_episode(env, teacher_policy("dry_cloth"), env.sampler(1), None).final_normalized, max(mean_strain)

    score, strain = hang({}, {})
    assert score > 0.7 and strain < 0.1, (score, strain)
    score, strain = hang({"stretch_timeconst": 0.02}, {"timestep": 0.01})
    assert score < 0.3 and strain > 0.1, (score, strain)


def test_three_boxes_one_picker_moves_one_box_per_step(make_small_env):
    env = make_small_env("three_boxes", num_pickers=1)
    ep = run_episode(env, one_picker_policy("three_boxes"), env.sampler(0), None)
    assert len(ep.actions) == 3 and ep.final_normalized > 0.95
    assert ep.normalized[0] < ep.normalized[1] < ep.normalized[2]


def test_cloth_one_picker_demos_make_progress(make_small_env):
    """Over a few variants: one fold swings with a micrometre of its actions (at 12x12 these
    four end between 0.05 and 0.39), so one episode pins nothing."""
    env = make_small_env("cloth_fold", num_pickers=1, cloth={"resolution": 12})
    finals = [run_episode(env, one_picker_policy("cloth_fold"), env.sampler(v), None).final_normalized
              for v in range(4)]
    assert min(finals) > 0.0 and np.mean(finals) > 0.15
    with pytest.raises(ValueError):
        teacher_policy("cloth_fold")(env, None)  # the teacher needs two pickers


def test_random_actions_pick_something(make_small_env):
    env = make_small_env("three_boxes", num_pickers=1, horizon=2)
    rng = np.random.default_rng(0)
    ep = run_episode(env, random_action, env.sampler(0), rng)
    assert all(ep.actions[i].shape == (6,) for i in range(2))
    assert abs(ep.final_normalized) < 1.0
    env.reset(env.sampler(0))
    env.step(random_action(env, rng))
    assert env.last_pick_place.grasped[0] is not None  # picks at a box, so it grasps it


def test_cloth_fold_random_places_near_the_cloth(make_small_env):
    """ClothFold's random actions place within random_place_bounds (the cloth's middle), so random data
    scores near 0 instead of dragging the fixed half across the action space."""
    env = make_small_env("cloth_fold", num_pickers=1, horizon=3)
    box = env.task.cfg.random_place_bounds
    rng = np.random.default_rng(0)
    scores = []
    for i in range(4):
        ts = env.reset(env.sampler(i))
        while not ts.last():
            action = random_action(env, rng)
            _, places = env.action_space.decode(action)
            assert np.all(places >= np.array(box.low) - 1e-9) and np.all(places <= np.array(box.high) + 1e-9)
            ts = env.step(action)
        scores.append(env.normalized_performance())
    assert abs(np.mean(scores)) < 0.5, scores


def test_random_pick_jitter_stays_in_the_grasp_radius_and_uniform_picks_often_miss(make_small_env):
    env = make_small_env("three_boxes", 1)
    env.reset(env.sampler(0))
    rng = np.random.default_rng(0)
    candidates, _ = env.task.grasp_candidates(env.physics)
    radius = env.task.cfg.pickers.grasp_radius

    def nearest(action):
        picks, _ = env.action_space.decode(action)
        return np.linalg.norm(candidates - picks[0], axis=1).min()

    jittered = [nearest(random_action(env, rng, pick_jitter=0.5)) for _ in range(200)]
    assert 0 < max(jittered) <= 0.5 * radius + 1e-9 and np.mean(jittered) > 0.1 * radius
    anywhere = [nearest(random_action(env, rng, uniform_pick_fraction=1.0)) for _ in range(200)]
    assert np.mean(np.array(anywhere) > radius) > 0.5
    exact = [nearest(random_action(env, rng)) for _ in range(50)]
    assert max(exact) < 1e-9


@pytest.mark.parametrize("pickers,steps", [(3, 1), (2, 2), (1, 3)])
def test_the_box_script_moves_k_boxes_a_step_with_any_number_of_pickers(make_small_env, pickers, steps):
    env = make_small_env("three_boxes", num_pickers=pickers, horizon=steps)
    for v in range(3):
        ep = run_episode(env, teacher_policy("three_boxes"), env.sampler(v), None)
        assert ep.final_normalized > 0.95, (pickers, v, ep.final_normalized)

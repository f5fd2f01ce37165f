"""One action is a whole pick-and-place: grasp within the radius, carry, release, settle."""

import mujoco
import numpy as np

from workers.sim import default_task_config
from workers.sim.physics import edge_strain
from workers.sim.pickers import carry_waypoints, choose_grasps, grasp_basin_centre


def test_the_grasp_basin_centre_lies_outward_at_a_border_and_on_an_isolated_or_inner_candidate():
    line = np.array([[0.02 * i, 0.0, 0.0] for i in range(5)])  # candidates 2 cm apart along x
    radius = 0.06
    end, inner = grasp_basin_centre(line, 0, radius), grasp_basin_centre(line, 2, radius)
    assert end[0] < -0.02 and abs(end[1]) < 1e-9 and end[2] == 0.0  # pushed out past the line's end
    np.testing.assert_allclose(inner, line[2], atol=1e-9)  # symmetric: its own position
    np.testing.assert_allclose(grasp_basin_centre(line[:1] + 1.0, 0, radius), line[0] + 1.0, atol=1e-9)
    assert choose_grasps(line, np.stack([end, inner]), radius) == [0, 2]  # the centre grasps the same one


def test_choose_grasps_nearest_within_radius():
    cands = np.array([[0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]], dtype=float)
    picks = np.array([[0.09, 0, 0], [0.2, 0, 0], [0.31, 0, 0.02]])
    assert choose_grasps(cands, picks, 0.05) == [1, None, 2]
    assert choose_grasps(np.zeros((0, 3)), picks[:1], 0.05) == [None]


def test_waypoints_lift_over_the_higher_end_and_floor():
    starts = np.array([[0.0, 0, 0.0], [0.1, 0, 0.05]])
    places = np.array([[0.5, 0, 0.1], [0.2, 0, 0.0]])
    w = carry_waypoints(starts, places, lift=0.1, floor=np.array([0.3, 0.0]), stagger=0.02)
    assert np.allclose(w[1][:, 2], [0.4, 0.17]) and np.allclose(w[2][:, 2], [0.4, 0.17])
    assert np.allclose(w[0], starts) and np.allclose(w[-1], places)


def test_corner_lands_near_the_place_point(make_small_env):
    env = make_small_env("cloth_fold")
    env.reset(env.sampler(0))
    corner = env.task.corner_ids(env.physics)[0]
    p = env.physics.particles()
    place = p[corner] + np.array([-0.12, -0.04, 0.0])  # outwards: drag the cloth by its corner
    env.step(env.action_space.encode(p[corner][None], place[None]))
    assert env.last_pick_place.grasped == (int(corner),)
    after = env.physics.particles()
    assert np.linalg.norm(after[corner, :2] - place[:2]) < 0.03
    assert np.abs(edge_strain(env.physics)).max() < 0.1  # settled cloth is not stretched
    assert after[:, 2].min() > -1e-3  # nothing under the ground


def test_a_grasp_patch_carries_the_grasped_particles_grid_neighbours_where_they_were(make_small_env):
    """A 5 cm patch on a 10x10 grid (4.4 cm apart): a corner and its two neighbours keep their
    offsets from the corner through the carry; one particle held lets them hang."""

    def carry(patch_radius: float) -> tuple[int, float]:
        env = make_small_env("dry_cloth", pickers={"grasp_patch_radius": patch_radius})
        env.reset(env.sampler(0))
        ph = env.physics
        corner = env.task.corner_ids(ph)[0]
        rest = ph.cloth_rest
        near = np.flatnonzero(np.linalg.norm(rest - rest[corner], axis=1) < 0.05)
        p0 = ph.particles()
        offsets = p0[near] - p0[corner]
        drift = []

        def watch(physics):
            mujoco.mj_forward(physics.m, physics.d)
            p = physics.particles()
            drift.append(np.linalg.norm(p[near] - p[corner] - offsets, axis=1).max())

        env.task.pick_and_place.on_step = watch
        env.step(env.action_space.encode(p0[corner][None], (p0[corner] + [0.0, 0.0, 0.2])[None]))  # straight up
        assert not ph.d.eq_active[np.r_[ph.grasp_eq_ids, ph.patch_eq_ids.ravel()]].any()  # all let go
        return len(near), max(drift)

    held, drift = carry(0.05)
    assert held == 3 and drift < 0.005, drift
    held, drift = carry(0.0)
    assert held == 3 and drift > 0.02, drift


def test_a_grasp_patch_holds_one_particle_on_grids_coarser_than_it_and_fits_its_equalities(make_small_env):
    env = make_small_env("dry_cloth", num_pickers=2, cloth={"resolution": 32})  # 1.29 cm apart, patch 1.1 cm
    assert env.physics.patch_eq_ids.shape == (2, 0)
    env.reset(env.sampler(0))
    assert len(env.task.grasp_patch(env.physics, 0)[0]) == 0
    env = make_small_env("dry_cloth", num_pickers=2, cloth={"resolution": 48})  # 0.85 cm: 4 neighbours inside
    assert env.physics.patch_eq_ids.shape == (2, 4)
    env.reset(env.sampler(0))
    corner, inner = env.task.corner_ids(env.physics)[0], env.task.grid(env.physics)[5, 5]
    assert len(env.task.grasp_patch(env.physics, corner)[0]) == 2 and len(env.task.grasp_patch(env.physics, inner)[0]) == 4


def test_box_lands_near_the_place_point(make_small_env):
    env = make_small_env("three_boxes")
    env.reset(env.sampler(0))
    boxes = env.task.objects(env.physics)
    place = boxes[1] + np.array([0.0, 0.1, 0.0])  # off the line, where nothing is in the way
    env.step(env.action_space.encode(boxes[1][None], place[None]))
    after = env.task.objects(env.physics)
    assert np.linalg.norm(after[1] - place) < 0.01
    assert np.allclose(after[[0, 2]], boxes[[0, 2]], atol=1e-3)  # the others stay


def test_a_box_set_down_onto_another_rests_on_it(make_small_env):
    """The place point lies inside the other box, as a learned policy's often does: the descent
    stops where the carried box touches it, so it comes to rest on top and the other stays."""
    for below in (0.0, 0.02):  # at the other box's centre, and 2 cm under it
        env = make_small_env("three_boxes")
        env.reset(env.sampler(0))
        boxes = env.task.objects(env.physics)
        place = boxes[1] + np.array([0.01, 0.0, -below])
        env.step(env.action_space.encode(boxes[0][None], place[None]))
        after = env.task.objects(env.physics)
        assert np.linalg.norm(after[1] - boxes[1]) < 0.005
        assert np.linalg.norm(after[0, :2] - place[:2]) < 0.01 and after[0, 2] > boxes[1, 2] + 0.04  # on top


def test_one_picker_setting_down_early_leaves_the_others_carrying(make_small_env):
    """Two pickers descend together; the one whose box lands on another lets go there, the other
    carries its box all the way down to its own place point."""
    env = make_small_env("three_boxes", num_pickers=2)
    env.reset(env.sampler(0))
    boxes = env.task.objects(env.physics)
    places = np.array([boxes[1] + [0.01, 0.0, -0.02], boxes[2] + [0.0, 0.1, 0.0]])
    env.step(env.action_space.encode(boxes[[0, 2]], places))
    after = env.task.objects(env.physics)
    assert after[0, 2] > boxes[1, 2] + 0.04 and np.linalg.norm(after[1] - boxes[1]) < 0.005  # on top of box 1
    pickers = env.physics.picker_positions()
    assert pickers[0, 2] > places[0, 2] + 0.04  # stopped where box 0 touched box 1
    assert np.allclose(pickers[1], places[1])  # the other went all the way down, holding its box
    assert np.linalg.norm(after[2] - places[1]) < 0.01


def _two_pickers_at_the_start(make_small_env, task):
    """A two-picker env of ``task`` reset to its first variant, and what can be grasped there."""
    env = make_small_env(task, num_pickers=2)
    variant = env.sampler(0)
    env.reset(variant)
    return env, variant, env.task.grasp_candidates(env.physics)[0]


def _one_step_outcomes(env, variant, *actions):
    """The particles after each action, each taken from ``variant``'s start."""
    outcomes = []
    for a in actions:
        env.reset(variant)
        outcomes.append(env.step(a).observation["particles"])
    return outcomes


def test_snapped_picks_lie_on_what_they_grasp_and_change_no_outcome(make_small_env):
    for task in ("three_boxes", "cloth_fold"):
        env, variant, objects = _two_pickers_at_the_start(make_small_env, task)
        near = objects[0] + np.array([0.01, -0.01, 0.02])  # inside the grasp sphere of objects[0]
        nowhere = env.action_space.high  # nothing within reach: left as it is
        places = np.stack([objects[0] + np.array([0.0, 0.05, 0.0]), nowhere * 0.9])
        action = env.action_space.encode(np.stack([near, nowhere]), places)
        snapped = env.snap_picks(action)
        picks, snapped_places = env.action_space.decode(snapped)
        np.testing.assert_allclose(picks, [objects[0], nowhere], atol=1e-12)
        np.testing.assert_allclose(snapped_places, places, atol=1e-12)
        np.testing.assert_array_equal(*_one_step_outcomes(env, variant, action, snapped))


def test_picks_snapped_to_the_grasp_basin_lie_outside_a_cloth_border_and_change_no_outcome(make_small_env):
    env, variant, particles = _two_pickers_at_the_start(make_small_env, "dry_cloth")
    centroid = particles.mean(axis=0)
    corner = int(np.argmax(np.linalg.norm(particles - centroid, axis=1)))
    inner = int(np.argmin(np.linalg.norm(particles - centroid, axis=1)))
    picks = particles[[corner, inner]] + np.array([0.005, 0.005, 0.01])
    places = picks + np.array([0.1, 0.0, 0.1])
    action = env.action_space.encode(picks, places)
    basin = env.snap_picks(action, "basin")
    (out, _), (on, _) = env.action_space.decode(basin), env.action_space.decode(env.snap_picks(action))
    reach = np.linalg.norm(particles[:, :2] - centroid[:2], axis=1).max()
    assert np.linalg.norm(out[0, :2] - centroid[:2]) > reach + 0.01  # outside the cloth, beyond its corner
    np.testing.assert_allclose(out[1], on[1], atol=1e-3)  # an inner particle's basin is centred on it
    first, second, third = _one_step_outcomes(env, variant, action, basin, env.snap_picks(action))
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(second, third)


def test_parked_pickers_are_the_ones_that_grasp_nothing_and_change_no_outcome(make_small_env):
    for task in ("three_boxes", "cloth_fold"):
        env, variant, objects = _two_pickers_at_the_start(make_small_env, task)
        grasping = objects[0] + np.array([0.01, -0.01, 0.02])
        out_of_reach = 0.5 * (env.action_space.low + env.action_space.high)
        out_of_reach[2] = env.action_space.high[2]  # above everything, beyond the grasp radius
        places = np.stack([objects[0] + np.array([0.0, 0.05, 0.0]), objects[-1]])
        action = env.action_space.encode(np.stack([grasping, out_of_reach]), places)
        parked = env.park_idle(action)
        picks, parked_places = env.action_space.decode(parked)
        idle = env.task.idle_point(env.physics)
        np.testing.assert_allclose(picks, [grasping, idle], atol=1e-12)
        np.testing.assert_allclose(parked_places, [places[0], idle], atol=1e-12)
        assert np.linalg.norm(objects - idle, axis=1).min() > env.task.cfg.pickers.grasp_radius
        np.testing.assert_allclose(*_one_step_outcomes(env, variant, action, parked), atol=1e-9)


def test_the_idle_point_stays_on_one_top_corner_as_the_boxes_move(make_small_env):
    env = make_small_env("three_boxes", num_pickers=1)
    space, pickers = env.action_space, env.task.cfg.pickers
    points = []
    for seed in range(6):
        env.reset(env.sampler(seed))
        points.append(env.task.idle_point(env.physics))
        objects = env.task.objects(env.physics)
        assert np.linalg.norm(objects - points[-1], axis=1).min() > pickers.grasp_radius + pickers.idle_clearance
    np.testing.assert_array_equal(points, np.tile([space.low[0], space.low[1], space.high[2]], (6, 1)))


def test_picker_grasping_nothing_changes_nothing(make_small_env):
    for task in ("cloth_fold", "three_boxes"):
        env = make_small_env(task, num_pickers=2)
        env.reset(env.sampler(0))
        qpos, qvel = env.physics.data.qpos.copy(), env.physics.data.qvel.copy()
        empty = np.array([env.action_space.high[0], env.action_space.high[1], env.action_space.high[2]])
        ts = env.step(env.action_space.encode(np.stack([empty, empty]), np.stack([empty * 0.9, empty * 0.8])))
        assert env.last_pick_place.grasped == (None, None) and env.last_pick_place.physics_steps == 0
        assert np.array_equal(env.physics.data.qpos, qpos) and np.array_equal(env.physics.data.qvel, qvel)
        assert np.allclose(ts.observation["pickers"], [empty * 0.9, empty * 0.8])


def test_one_empty_picker_does_not_disturb_the_other(make_small_env):
    env = make_small_env("three_boxes", num_pickers=2)
    env.reset(env.sampler(0))
    boxes = env.task.objects(env.physics)
    empty = np.array(env.action_space.high)
    goal = boxes[0] + np.array([0.0, -0.1, 0.0])
    env.step(env.action_space.encode(np.stack([boxes[0], empty]), np.stack([goal, empty * 0.9])))
    assert env.last_pick_place.grasped == (0, None)
    after = env.task.objects(env.physics)
    assert np.linalg.norm(after[0] - goal) < 0.01 and np.allclose(after[1:], boxes[1:], atol=1e-3)


class _Speeds:
    """Graspables stub with fixed speeds (only what settling reads)."""

    def __init__(self, speeds):
        self._speeds = np.asarray(speeds, dtype=float)

    def speeds(self, physics):
        return self._speeds


def test_settle_quantile_ignores_a_few_jittering_particles():
    from workers.sim.config import PickerConfig
    from workers.sim.pickers import PickAndPlace

    speeds = np.r_[np.full(95, 0.001), np.full(5, 0.5)]  # 5 % of the particles still jitter
    assert PickAndPlace(PickerConfig(settle_quantile=0.9, settle_speed=0.05), _Speeds(speeds))._settled(None)
    assert not PickAndPlace(PickerConfig(settle_quantile=1.0, settle_speed=0.05), _Speeds(speeds))._settled(None)
    assert not PickAndPlace(PickerConfig(settle_quantile=0.9, settle_speed=0.05), _Speeds(speeds * 100))._settled(None)


def test_cloth_drag_decays_a_free_particles_velocity(make_small_env):
    """cloth.drag is the rate (1/s) at which a free particle slows (MuJoCo's viscous medium)."""
    import mujoco

    env = make_small_env("cloth_fold", cloth={"resolution": 10, "drag": 5.0}, physics={"gravity": (0.0, 0.0, 0.0)})
    ph = env.physics
    ph.d.qpos[ph._cloth_qpos[:, 2]] += 0.2  # in the air, touching nothing
    ph.d.qvel[ph._cloth_dof[:, 2]] = 1.0
    mujoco.mj_step(ph.m, ph.d, 20)
    assert np.allclose(ph.d.qvel[ph._cloth_dof[:, 2]], np.exp(-5.0 * 20 * ph.dt), rtol=0.05)


def test_fold_takes_few_physics_steps(make_small_env):
    """The issue-3 defaults: a teacher fold (carry + settle) takes well under a second of simulated time."""
    from workers.sim.policies import teacher_policy

    env = make_small_env("cloth_fold", num_pickers=2, horizon=1, cloth={"resolution": 12})
    env.reset(env.sampler(0))
    env.step(teacher_policy("cloth_fold")(env, None))
    assert env.last_pick_place.physics_steps * env.physics.dt < 0.8


def test_lift_carry_and_descent_each_go_at_their_own_speed(make_small_env):
    """Each step of a segment moves the picker by that segment's speed times the step (up to the
    rounding to whole steps); without lift_speed and carry_speed the whole carry goes at
    ``speed``, as DryCloth's shipped pickers do."""
    speeds = {"lift": 2.4, "carry": 1.2}

    def segment_speeds(pickers: dict) -> dict[str, float]:
        env = make_small_env("dry_cloth", pickers=pickers)
        env.reset(env.sampler(0))
        ph = env.physics
        track = [ph.picker_positions()[0]]
        env.task.pick_and_place.on_step = lambda physics: track.append(physics.picker_positions()[0])
        corner = ph.particles()[env.task.corner_ids(ph)[0]]
        env.step(env.action_space.encode(corner[None], np.array([[0.04, corner[1], 0.15]])))  # over the rail
        moves = np.diff(np.array(track), axis=0)
        up, across, down = moves[:, 2] > 1e-9, np.abs(moves[:, 0]) > 1e-9, moves[:, 2] < -1e-9
        return {name: float(np.linalg.norm(moves[part], axis=1).max() / ph.dt) for name, part in
                (("lift", up & ~across), ("carry", across & ~up & ~down), ("descent", down & ~across))}

    shipped_pickers = default_task_config("dry_cloth").pickers
    descent = shipped_pickers.speed
    assert shipped_pickers.lift_speed is None
    fast = segment_speeds({"lift_speed": speeds["lift"], "carry_speed": speeds["carry"]})
    for name, speed in (*speeds.items(), ("descent", descent)):
        assert 0.8 * speed < fast[name] <= speed * (1 + 1e-9), (name, fast)
    shipped = segment_speeds({})
    assert all(0.8 * descent < v <= descent * (1 + 1e-9) for v in shipped.values()), shipped

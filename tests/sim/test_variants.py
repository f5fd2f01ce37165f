import numpy as np

from workers.sim import VariantSampler, default_task_config
from workers.sim.variants import box_move_order


def test_seeded_and_order_free():
    cfg = default_task_config("dry_cloth")
    a, b = VariantSampler(cfg, 7), VariantSampler(cfg, 7)
    assert a(3) == b(3)
    assert a.sample(5) == [b(i) for i in range(5)]
    assert a(3) != VariantSampler(cfg, 8)(3)
    for v in a.sample(20):
        assert abs(v.cloth_rotation_deg) <= cfg.rotation_deg
        assert cfg.cloth_x_range[0] <= v.cloth_offset[0] <= cfg.cloth_x_range[1]
        assert cfg.cloth_y_range[0] <= v.cloth_offset[1] <= cfg.cloth_y_range[1]
    assert type(a(0)).model_validate_json(a(0).model_dump_json()) == a(0)


def test_box_starts_respect_the_layout():
    cfg = default_task_config("three_boxes")
    goals = np.array(cfg.goals)
    for v in VariantSampler(cfg, 0).sample(30):
        s = np.array(v.box_starts)
        assert np.all((s >= cfg.line_start) & (s <= cfg.line_end))
        assert np.all(np.abs(s - goals) >= cfg.min_start_goal_distance)
        gaps = np.abs(s[:, None] - s[None, :])[np.triu_indices(3, 1)]
        assert np.all(gaps >= cfg.boxes.size + cfg.min_box_gap)
        assert box_move_order(s, goals, cfg.boxes.size + cfg.min_box_gap) is not None


def test_box_move_order():
    goals = np.array([0.4, 0.5, 0.6])
    # Box 1 sits on box 0's goal: box 1 must go first.
    order = box_move_order(np.array([0.7, 0.4, 0.3]), goals, 0.07)
    assert order is not None and order.index(1) < order.index(0)
    # Two boxes on each other's goals: no order works.
    assert box_move_order(np.array([0.5, 0.4, 0.75]), goals, 0.07) is None

"""Converting one teacher demo, with the true simulator as the model (so only the optimizer and
the schedule are on trial)."""

from __future__ import annotations

import numpy as np

from workers.planning.convert import PlannerConfig, convert_demo
from workers.planning.models import SimulatorModel
from workers.sim import ThreeBoxesConfig, make_env
from workers.sim.policies import teacher_policy


def test_a_one_picker_student_reaches_the_three_box_teachers_goal():
    cfg = ThreeBoxesConfig(camera={"render": False})
    with make_env(cfg.model_copy(update={"horizon": 1}), 3) as teacher, make_env(cfg, 1) as student, \
            make_env(cfg, 1) as oracle:
        variant = teacher.sampler(0)
        start = teacher.reset(variant).observation["particles"]
        goal = teacher.step(teacher_policy("three_boxes")(teacher, np.random.default_rng(0))).observation["particles"]
        assert teacher.normalized_performance() > 0.99
        planner = PlannerConfig(budget=4000, iterations=8, cost={"steps": "final"})
        conversion = convert_demo(np.stack([start, goal]), variant, student, SimulatorModel(oracle), planner,
                                  np.random.default_rng(0))
        assert conversion.actions.shape == (3, 6) and len(conversion.plan_costs) == 3
        student.reset(variant)
        for action in conversion.actions:
            student.step(action)
        assert student.normalized_performance() > 0.9
        assert np.abs(student.task.get_observation(student.physics)["particles"] - goal).max() < 0.03

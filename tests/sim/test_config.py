import mujoco
import pytest
from pydantic import ValidationError

from workers.sim import ClothFoldConfig, DryClothConfig, ThreeBoxesConfig, default_task_config, parse_task_config
from workers.sim import measure, scene, sensitivity
from workers.sim.config import TASK_NAMES, json_object, measuring_config, override_error


def test_defaults_parse_by_task_name():
    for name, cls in zip(TASK_NAMES, (ClothFoldConfig, DryClothConfig, ThreeBoxesConfig)):
        cfg = parse_task_config({"task": name})
        assert isinstance(cfg, cls)
        assert cfg.horizon == 3
        assert (cfg.camera.width, cfg.camera.height) == (32, 32)
    assert default_task_config("cloth_fold").cloth.resolution == 16


def test_nested_overrides_and_strictness():
    cfg = default_task_config("dry_cloth", cloth={"resolution": 24, "mass": 0.2}, horizon=1)
    assert cfg.cloth.resolution == 24 and cfg.cloth.mass == 0.2 and cfg.horizon == 1
    with pytest.raises(ValidationError):
        default_task_config("cloth_fold", colth={"resolution": 8})
    with pytest.raises(ValidationError):
        ClothFoldConfig(horizon=0)
    with pytest.raises(ValidationError):
        parse_task_config({"task": "no_such_task"})


def test_nested_overrides_keep_the_task_defaults():
    cfg = default_task_config("three_boxes", pickers={"speed": 0.5})
    assert cfg.pickers.speed == 0.5
    assert cfg.pickers.grasp_radius == ThreeBoxesConfig().pickers.grasp_radius
    assert cfg.pickers.lift_stagger == ThreeBoxesConfig().pickers.lift_stagger > 0
    assert default_task_config("dry_cloth", camera={"width": 64}).camera.lookat == DryClothConfig().camera.lookat


def test_three_boxes_fits_a_panda():
    cfg = default_task_config("three_boxes")
    assert cfg.boxes.size < 0.08
    base = cfg.robot_base.position[0]
    for x in (cfg.line_start, cfg.line_end, *cfg.goals):
        assert 0.3 <= x - base <= 0.75
    with pytest.raises(ValidationError):
        default_task_config("three_boxes", line_end=0.9)
    with pytest.raises(ValidationError):
        default_task_config("three_boxes", boxes={"size": 0.09})


def test_a_three_boxes_config_without_any_start_layout_is_refused_where_it_is_written():
    """Before, it validated and every episode's worker failed drawing the first variant."""
    with pytest.raises(ValidationError, match="no start layout of the three boxes fits"):
        default_task_config("three_boxes", line_start=0.3, line_end=0.4)
    with pytest.raises(ValidationError, match="min_start_goal_distance 0.3 m"):
        default_task_config("three_boxes", min_start_goal_distance=0.3)
    assert default_task_config("three_boxes", min_box_gap=0.03).min_box_gap == 0.03  # tighter, still possible


def test_finer_cloths_get_stiffer_edges_a_shorter_step_and_particles_that_fit_the_grid():
    def world(resolution, **cloth):
        return default_task_config("dry_cloth", cloth={"resolution": resolution, **cloth})

    for n in (8, 16):  # the grids every result was made on keep the tuned values
        cfg = world(n)
        assert (cfg.cloth.edge_timeconst, cfg.timestep, cfg.cloth.particle_radius) == (0.02, 0.01, 0.004)
    cfg = world(32)
    assert (cfg.cloth.edge_timeconst, cfg.timestep, cfg.cloth.particle_radius) == pytest.approx((0.01, 0.005, 0.004))
    cfg = world(80)
    assert cfg.cloth.edge_timeconst == pytest.approx(0.004) and cfg.timestep == pytest.approx(0.002)
    assert 2 * cfg.cloth.particle_radius < cfg.cloth.spacing
    # what is written wins; a softer constant does not lengthen the step
    assert world(32, stretch_timeconst=0.03).cloth.edge_timeconst == 0.03
    assert world(16, stretch_timeconst=0.04).timestep == 0.01
    assert default_task_config("dry_cloth", physics={"timestep": 0.02}).timestep == 0.02
    assert default_task_config("three_boxes").timestep == 0.01
    with pytest.raises(ValidationError, match=r"radius 0.004 m makes neighbouring particles overlap: the spacing is 0.00506"):
        world(80, radius=0.004)


def test_the_world_is_built_with_the_derived_step_constant_and_radius():
    cfg = default_task_config("cloth_fold", cloth={"resolution": 64})
    m = mujoco.MjModel.from_xml_string(scene.cloth_fold_xml(cfg, 2))  # 4 mm particles would not compile at 64x64
    flex_edges = m.eq_type == mujoco.mjtEq.mjEQ_FLEX
    assert m.opt.timestep == pytest.approx(cfg.timestep) == pytest.approx(0.0025)
    assert m.eq_solref[flex_edges, 0] == pytest.approx([0.005])
    assert m.flex_radius[0] == pytest.approx(cfg.cloth.particle_radius)
    assert cfg.cloth.particle_radius < cfg.cloth.base_radius


def test_a_measuring_tools_override_merges_with_the_resolution_and_a_bad_one_is_refused_by_name():
    cfg = measuring_config("cloth_fold", 8, {"cloth": {"mass": 0.2}, "physics": {"cone": "elliptic"}}, horizon=1)
    assert (cfg.cloth.resolution, cfg.cloth.mass, cfg.physics.cone, cfg.horizon) == (8, 0.2, "elliptic", 1)
    assert cfg.cloth.friction == ClothFoldConfig().cloth.friction
    assert measuring_config("three_boxes", 8, {}).boxes == ThreeBoxesConfig().boxes
    assert override_error(["cloth_fold", "three_boxes"], 16, {"physics": {"cone": "elliptic"}}) is None
    error = override_error(["three_boxes"], 16, {"cloth": {"mass": 0.2}})
    assert error.startswith("--override does not fit three_boxes's config") and "cloth" in error
    assert "cloth" in override_error(["cloth_fold"], 16, {"cloth": 5})
    assert json_object('{"a": 1}') == {"a": 1}
    with pytest.raises(ValueError, match="JSON object"):
        json_object("[1]")


def test_the_sensitivity_tool_refuses_a_bad_override_before_simulating(capsys):
    with pytest.raises(SystemExit) as exit_info:
        sensitivity.main(["--tasks", "cloth_fold", "--override", '{"physics": {"cone": "round"}}'])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--override does not fit cloth_fold's config" in err and "physics.cone" in err


def test_the_measuring_tool_refuses_a_policy_it_does_not_know_and_measures_one_it_does(capsys):
    with pytest.raises(SystemExit) as exit_info:
        measure.main(["--policies", "one_picker"])  # D_demo1p's script is "demo1p"
    assert exit_info.value.code == 2 and "invalid choice: 'one_picker'" in capsys.readouterr().err
    measure.main(["--episodes", "1", "--tasks", "three_boxes", "--policies", "teacher", "demo1p"])
    rows = [line.split(" | ") for line in capsys.readouterr().out.splitlines()[2:]]
    assert [r[1] for r in rows] == ["teacher", "demo1p"] and all(float(r[2].split(" ± ")[0]) > 0.9 for r in rows)

"""Typed configs of the simulated tasks: the single source of every default.

World convention: z is up, the ground is the plane z = 0, lengths in metres, masses in kg.
Every number the simulation uses (geometry, physics, picker motion, camera, metrics, variant
ranges) is a field here; the other modules read them and carry no constants of their own.

Pick one task config by its ``task`` field (``cloth_fold``, ``dry_cloth``, ``three_boxes``);
``parse_task_config`` turns a plain dict (e.g. from YAML) into the right model.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

#: m; distances on the flat grid within this of a limit count as inside it (rounding)
GRID_TOLERANCE = 1e-9

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Bounds(_Frozen):
    """An axis-aligned box in the task frame."""

    low: Vec3
    high: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> Bounds:
        if any(lo >= hi for lo, hi in zip(self.low, self.high)):
            raise ValueError(f"bounds low {self.low} must be below high {self.high} on every axis")
        return self


class PhysicsConfig(_Frozen):
    """MuJoCo <option>: integrator and solver."""

    timestep: float | None = Field(
        None,
        gt=0,
        description="s; None: base_timestep, or half the cloth's edge time constant where that is smaller (MuJoCo "
        "softens any time constant under two steps, refsafe). At 0.02 contacts soften and a hung cloth creeps off the rail",
    )
    base_timestep: float = Field(0.01, gt=0, description="s, the step when timestep is None and no cloth needs a smaller one")
    integrator: Literal["implicitfast", "implicit", "Euler", "RK4"] = "implicitfast"
    solver: Literal["Newton", "CG", "PGS"] = "Newton"
    iterations: int = Field(30, ge=1, description="constraint solver iterations per step")
    ls_iterations: int = Field(10, ge=1, description="line-search iterations per solver iteration")
    tolerance: float = Field(1e-6, gt=0, description="solver early-termination tolerance")
    cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    gravity: Vec3 = (0.0, 0.0, -9.81)


class PickerConfig(_Frozen):
    """How one pick-and-place action is carried out by the pickers."""

    speed: float = Field(0.3, gt=0, description="m/s, picker speed while holding something (the whole carry, unless "
                         "lift_speed or carry_speed says otherwise for its part)")
    lift_speed: float | None = Field(
        None, gt=0, description="m/s up from the pick point to the carry height, holding something; None: speed. The "
        "cloth hangs from the pickers and touches only the ground there, so it may go faster than where it slides "
        "over an obstacle"
    )
    carry_speed: float | None = Field(
        None, gt=0, description="m/s across at the carry height to above the place point, holding something; None: "
        "speed. The descent onto the place point always goes at speed"
    )
    grasp_radius: float = Field(0.06, gt=0, description="m, nearest particle/box within this")
    idle_clearance: float = Field(
        0.05, ge=0, description="m beyond the grasp radius that the idle point keeps from everything graspable"
    )
    lift_height: float = Field(0.1, ge=0, description="m, carry height above the highest of pick, place and any obstacle crossed")
    settle_time_max: float = Field(1.5, ge=0, description="s of simulated time to let things settle after release")
    settle_speed: float = Field(0.05, gt=0, description="m/s; settling stops once the settle_quantile of particle speeds is slower")
    settle_quantile: float = Field(
        0.9,
        gt=0,
        le=1,
        description="which speed quantile must drop below settle_speed: 1 is the fastest particle (or box); 0.9 "
        "ignores the few particles that jitter in ground contact long after the cloth's shape stopped changing",
    )
    settle_check_every: int = Field(5, ge=1, description="physics steps between settle checks")
    motion_profile: Literal["linear", "smooth"] = Field(
        "linear", description="per segment: constant speed, or a cubic ease-in/out (peak 1.5x the mean speed)"
    )
    grasp_solimp: tuple[float, float, float] = Field(
        (0.99, 0.999, 0.001), description="grasp equality solimp; a softer grasp lets the cloth slip out under load"
    )
    grasp_solref: tuple[float, float] = (0.02, 1.0)
    grasp_patch_radius: float = Field(
        0.0,
        ge=0,
        description="m on the cloth at rest: a picker that grasps a particle also holds the particles that lie within "
        "this of it on the flat grid, each where it was (a gripper pinches an area; one 5 mm particle of an 80x80 cloth "
        "carrying half of it tears the edges around it); 0 holds the one particle",
    )
    marker_radius: float = Field(0.01, gt=0, description="m, the pickers' visual spheres (no collision)")
    marker_rgba: RGBA = (1.0, 1.0, 1.0, 1.0)
    home: Vec3 = Field((0.0, 0.0, 0.5), description="where the pickers wait after a reset")
    home_spacing: float = Field(0.1, ge=0, description="m between pickers along x at home")
    lift_stagger: float = Field(
        0.0, ge=0, description="m, picker i carries this much higher than picker i-1 (keeps boxes apart)"
    )
    release_on_contact: bool = Field(
        False,
        description="in the descent onto the place point a picker stops, and lets go, once what it holds touches "
        "anything (the others go on): a box set down onto another comes to rest on it instead of being driven "
        "through it (the stiff grasp then launches the other box up to a metre away)",
    )


class CameraConfig(_Frozen):
    """The fixed camera of the image observation (rendered offscreen on CPU)."""

    width: int = Field(32, ge=1)
    height: int = Field(32, ge=1)
    render: bool = Field(True, description="False leaves the image observation out")
    lookat: Vec3 = (0.0, 0.0, 0.0)
    distance: float = Field(1.2, gt=0)
    azimuth_deg: float = Field(90.0, description="direction of view: 0 looks along +x, 90 along +y")
    elevation_deg: float = Field(-60.0, description="negative looks down")
    fovy_deg: float = Field(45.0, gt=0, lt=180)


class ClothConfig(_Frozen):
    """A square MuJoCo flexcomp grid cloth."""

    resolution: int = Field(16, ge=2, description="particles per side (the paper: 80)")
    size: float = Field(0.4, gt=0, description="m, side length")
    mass: float = Field(0.1, gt=0, description="kg, whole cloth")
    friction: float = Field(0.8, ge=0, description="sliding friction against everything")
    stretch_timeconst: float | None = Field(
        None,
        gt=0,
        description="s, solref time constant of the edge equalities: smaller is stiffer (>= 2 physics steps); None: "
        "reference_timeconst up to reference_resolution particles a side, times reference_resolution / n above",
    )
    reference_timeconst: float = Field(0.02, gt=0, description="s, the edges' time constant the 16x16 cloth was tuned at")
    reference_resolution: int = Field(
        16, ge=2, description="particles a side up to which the edges keep reference_timeconst (see edge_timeconst)"
    )
    stretch_solimp: tuple[float, float, float] = Field(
        (0.99, 0.999, 0.001), description="solimp of the edge equalities; the default (0.9, 0.95) lets a lifted cloth stretch ~50%"
    )
    edge_damping: float = Field(0.01, ge=0, description="passive damping along the edges")
    drag: float = Field(
        16.0,
        ge=0,
        description="1/s, air drag on each particle as a velocity decay rate (MuJoCo's viscous medium): "
        "a swinging or falling cloth comes to rest sooner; terminal fall speed g / drag",
    )
    inertia_box: float = Field(
        0.005, gt=0, description="m, flexcomp inertiabox: half-side of each particle's equivalent inertia box (the viscous drag's radius)"
    )
    radius: float | None = Field(
        None,
        gt=0,
        description="m, particle collision radius (half thickness); None: base_radius, or radius_spacing_fraction of "
        "the particle spacing where that is smaller",
    )
    base_radius: float = Field(0.004, gt=0, description="m, the particles' radius on grids coarse enough for it")
    radius_spacing_fraction: float = Field(
        0.45, gt=0, le=0.5, description="of the particle spacing, the radius on finer grids (MuJoCo refuses particles that "
        "overlap: spacing >= 2 radius; 4 mm overlaps from 52x52 on a 0.4 m cloth)"
    )
    rgba: RGBA = (0.95, 0.55, 0.2, 1.0)

    @model_validator(mode="after")
    def _particles_apart(self) -> ClothConfig:
        if self.radius is not None and 2 * self.radius > self.spacing:
            raise ValueError(
                f"radius {self.radius} m makes neighbouring particles overlap: the spacing is {self.spacing:.6g} m "
                f"(size {self.size} m over {self.resolution} particles a side), and MuJoCo needs it at least twice "
                f"the radius; leave radius unset ({self.radius_spacing_fraction} of the spacing here) or make it at "
                f"most {self.spacing / 2:.6g} m")
        return self

    @property
    def spacing(self) -> float:
        """m between neighbouring particles."""
        return self.size / (self.resolution - 1)

    def grid_offsets_within(self, distance: float) -> int:
        """How many particles of the flat grid lie within ``distance`` of an inner one, itself
        included (a grasp patch's most)."""
        reach = int(distance // self.spacing)
        return sum(1 for i in range(-reach, reach + 1) for j in range(-reach, reach + 1)
                   if math.hypot(i, j) * self.spacing <= distance + GRID_TOLERANCE)

    @property
    def particle_radius(self) -> float:
        if self.radius is not None:
            return self.radius
        return min(self.base_radius, self.radius_spacing_fraction * self.spacing)

    @property
    def edge_timeconst(self) -> float:
        """The edge equalities' time constant, s.

        How far a soft edge gives under a load grows with the load's acceleration of its
        particles, and each particle weighs mass / n^2: at 0.02 s a 32x32 cloth carried by two
        corners stretched the edges next to them to 5-7 times their length, tore there and fell
        (DryCloth's teacher p-hat 0, ClothFold's 0.55). A constant shrinking as 1/n (with the
        physics step at half of it) keeps both teachers at 0.85-0.95 up to 80x80, DryCloth's
        with its grasp patch (workers/sim/README.md).
        """
        if self.stretch_timeconst is not None:
            return self.stretch_timeconst
        return self.reference_timeconst * min(1.0, self.reference_resolution / self.resolution)


class _TaskBase(_Frozen):
    #: The scene looks the same from every direction about the vertical, so a logged episode
    #: turned about it is an episode of a turned variant (`workers.sim.turn`).
    turnable: ClassVar[bool] = False

    horizon: int = Field(3, ge=1, description="pick-and-place actions per episode (student 3, teacher 1)")
    physics: PhysicsConfig = PhysicsConfig()
    pickers: PickerConfig = PickerConfig()
    camera: CameraConfig = CameraConfig()
    ground_friction: float = Field(0.8, ge=0)
    ground_rgba: RGBA = (0.35, 0.4, 0.45, 1.0)

    @property
    def timestep(self) -> float:
        """The physics step, s: ``physics.timestep`` when set, else ``physics.base_timestep`` or
        half the finest time constant a part of the world needs, whichever is smaller."""
        if self.physics.timestep is not None:
            return self.physics.timestep
        finest = self._finest_timeconst()
        return self.physics.base_timestep if finest is None else min(self.physics.base_timestep, finest / 2.0)

    def _finest_timeconst(self) -> float | None:
        return None


class _ClothTaskBase(_TaskBase):
    cloth: ClothConfig = ClothConfig()

    @property
    def grasp_patch_size(self) -> int:
        """The most particles one picker holds: the grasped one and its patch on the flat grid."""
        return self.cloth.grid_offsets_within(self.pickers.grasp_patch_radius)

    def _finest_timeconst(self) -> float | None:
        return self.cloth.edge_timeconst


class ClothFoldConfig(_ClothTaskBase):
    """Fold a flat square cloth in half along its centre line (between grid columns).

    The cloth's left half (grid columns ix < n/2) should land on the right half; the right half
    should stay where it started.
    """

    task: Literal["cloth_fold"] = "cloth_fold"
    turnable: ClassVar[bool] = True
    action_bounds: Bounds = Bounds(low=(-0.5, -0.5, 0.0), high=(0.5, 0.5, 0.4))
    rotation_deg: float = Field(45.0, ge=0, description="variants rotate the cloth uniformly in ±this")
    translation: float = Field(0.0, ge=0, description="m, variants shift the cloth uniformly in ±this on x and y")
    fixed_half_penalty: float = Field(1.2, ge=0, description="weight on the fixed half moving (the paper: 1.2)")
    place_height: float = Field(0.01, ge=0, description="m, the scripts place corners this high")
    one_picker_place_raise: float = Field(
        0.06,
        ge=0,
        description="m above place_height where the one-picker script lets go: the carried cloth settles onto its "
        "mirror instead of being pushed into it (one picker, middle first then the corners, 40 variants: 0.569 at "
        "2 cm, 0.598 at 6 cm, 0.540 at 10 cm)",
    )
    pickers: PickerConfig = Field(
        PickerConfig(speed=2.0, lift_height=0.075),
        description="fast carries (2 m/s, 7.5 cm over the cloth) fold as well as 0.3 m/s did once the cloth has drag",
    )
    random_place_bounds: Bounds = Field(
        Bounds(low=(-0.1, -0.1, 0.0), high=(0.1, 0.1, 0.1)),
        description="random-action policy places within this box: the middle of the cloth (10 cm around its "
        "centre, inside every variant's footprint), up to 10 cm high. Random picks are anywhere on the cloth, "
        "so places over the whole action space drag the fixed half far (mean p-hat -1.3); within the cloth's "
        "+-0.2 m square -0.37, within this box -0.18 (16x16, 10 variants)",
    )
    camera: CameraConfig = CameraConfig(lookat=(0.0, 0.0, 0.0), distance=1.0, elevation_deg=-70.0)


class PlankConfig(_Frozen):
    """The drying rack: a static bar along y, raised above the ground (no legs).

    ``shape="capsule"`` is a round rail of diameter ``thickness`` (``height`` unused); ``"box"``
    is a plank ``thickness`` × ``height``. Either must be thicker than the cloth's particle
    spacing, or the cloth can slip through between particles.
    """

    shape: Literal["box", "capsule"] = "capsule"
    x: float = Field(0.0, description="m, centre of the bar along x")
    top: float = Field(0.3, gt=0, description="m, height of the bar's top face")
    thickness: float = Field(0.05, gt=0, description="m, across the bar (x); the rail's diameter")
    height: float = Field(0.05, gt=0, description="m, vertical size of a box plank")
    length: float = Field(1.0, gt=0, description="m, along y")
    friction: float = Field(
        0.5, ge=0, description="the rail's friction wins over the cloth's (geom priority); at 1.0 the cloth sticks and tears"
    )
    rgba: RGBA = (0.55, 0.35, 0.2, 1.0)


class DryClothConfig(_ClothTaskBase):
    """Pick a cloth up from the ground and hang it over a plank, spread along the plank."""

    task: Literal["dry_cloth"] = "dry_cloth"
    cloth: ClothConfig = Field(
        ClothConfig(drag=8.0),
        description="half ClothFold's drag: a carry over the rail pulls the whole cloth through the air, and at "
        "16/s the drag stretches it ~10 % on average",
    )
    plank: PlankConfig = PlankConfig()
    action_bounds: Bounds = Bounds(low=(-0.6, -0.5, 0.0), high=(0.4, 0.5, 0.6))
    rotation_deg: float = Field(45.0, ge=0, description="variants rotate the cloth uniformly in ±this")
    cloth_x_range: tuple[float, float] = Field(
        (-0.3, -0.15), description="m, variants place the cloth centre's x in this range (plank at plank.x)"
    )
    cloth_y_range: tuple[float, float] = (-0.1, 0.1)
    ground_clearance: float = Field(
        0.02, ge=0, description="m, a particle counts as hanging only above this height (plus its radius)"
    )
    support_tolerance: float = Field(
        0.01, ge=0, description="m; the cloth rests on the plank when a particle is this close to its surface"
    )
    random_place_bounds: Bounds = Field(
        Bounds(low=(-0.15, -0.3, 0.1), high=(0.15, 0.3, 0.45)),
        description="random-action policy places within this box (near the plank)",
    )
    hang_depth: float = Field(
        0.5, gt=0, le=1, description="scripts hang this fraction of the cloth on the far side"
    )
    hang_separation: float = Field(
        0.9, gt=0, le=1, description="scripts hold the two corners this fraction of the side apart (taut at 1 stretches the edge)"
    )
    far_offset: float = Field(0.04, ge=0, description="m past the plank's far face where scripts place")
    pickers: PickerConfig = Field(
        PickerConfig(speed=0.6, grasp_patch_radius=0.011),
        description="0.6 m/s: faster carries stretch the cloth more than 10 % on average where it snags under "
        "the rail, and leave it swinging so that it slides back off the far side (a 5 cm lift hangs the "
        "teacher's cloth as well, but random carries then drape it over the rail by chance: random p-hat 0.2). "
        "lift_speed 2.4 and carry_speed 1.2 (the descent at 0.6) take a teacher action from 246 to 159 physics "
        "steps and hang the teacher's cloth as well, but the policy trained in that world scores 0.73 against "
        "0.82 over the same dmfd seeds (workers/sim/README.md), so the whole carry goes at 0.6. "
        "A 1.1 cm grasp patch: under the particle spacing up to 32x32 (1.29 cm), which grasp one particle; 5 "
        "particles at 48x48 and 13 at 80x80, whose corners tear under half the hung cloth held by one",
    )
    spread_weight: float = Field(
        0.2, ge=0, le=1, description="performance = (1 - w) * hanging fraction + w * spread along the plank"
    )
    camera: CameraConfig = CameraConfig(lookat=(-0.1, 0.0, 0.12), distance=1.1, azimuth_deg=60.0, elevation_deg=-35.0)


class BoxConfig(_Frozen):
    size: float = Field(0.05, gt=0, lt=0.08, description="m, cube side (a Panda gripper opens to 8 cm)")
    mass: float = Field(0.1, gt=0)
    friction: float = Field(0.8, ge=0)
    rgbas: tuple[RGBA, RGBA, RGBA] = ((0.85, 0.2, 0.2, 1.0), (0.2, 0.75, 0.25, 1.0), (0.2, 0.35, 0.85, 1.0))


class RobotBaseConfig(_Frozen):
    """Where a Franka Panda's base sits in the task frame (for the deploy mapping)."""

    position: Vec3 = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    reach_min: float = Field(0.3, gt=0, description="m, closest comfortable reach from the base")
    reach_max: float = Field(0.75, gt=0, description="m, farthest comfortable reach from the base")


class ThreeBoxesConfig(_TaskBase):
    """Three boxes on a line (the task frame's x axis at y = 0) to move to their goals.

    The Panda base sits at ``robot_base`` (default: the task-frame origin, facing +x), so the line
    from ``line_start`` to ``line_end`` lies 0.3–0.75 m in front of it.
    """

    task: Literal["three_boxes"] = "three_boxes"
    boxes: BoxConfig = BoxConfig()
    robot_base: RobotBaseConfig = RobotBaseConfig()
    line_start: float = Field(0.3, description="m, x of the line's near end")
    line_end: float = Field(0.75, description="m, x of the line's far end")
    goals: tuple[float, float, float] = Field((0.36, 0.525, 0.69), description="m, goal x of boxes 0, 1, 2")
    min_start_goal_distance: float = Field(0.08, ge=0, description="m, variants start each box this far from its goal")
    min_box_gap: float = Field(0.02, ge=0, description="m of free space between boxes at the start")
    action_bounds: Bounds = Bounds(low=(0.25, -0.15, 0.0), high=(0.8, 0.15, 0.2))
    place_clearance: float = Field(0.002, ge=0, description="m, scripts release a box this far above the table")
    pickers: PickerConfig = PickerConfig(
        grasp_radius=0.05, lift_height=0.08, lift_stagger=0.07, home=(0.5, 0.0, 0.3), release_on_contact=True
    )
    camera: CameraConfig = CameraConfig(lookat=(0.525, 0.0, 0.02), distance=0.55, elevation_deg=-35.0)

    @model_validator(mode="after")
    def _within_reach(self) -> ThreeBoxesConfig:
        lo = self.robot_base.reach_min - 1e-9
        hi = self.robot_base.reach_max + 1e-9
        base_x = self.robot_base.position[0]
        for x in (self.line_start, self.line_end, *self.goals):
            if not lo <= x - base_x <= hi:
                raise ValueError(f"x={x} is outside the Panda's reach [{lo}, {hi}] from its base")
        if not self.line_start < self.line_end:
            raise ValueError("line_start must be below line_end")
        return self

    @model_validator(mode="after")
    def _has_a_start_layout(self) -> ThreeBoxesConfig:
        """Checked here, not when the first episode is drawn: a run would fail in its worker."""
        from workers.sim.variants import has_box_layout  # variants imports this module

        if not has_box_layout(self):
            raise ValueError(
                f"no start layout of the three boxes fits: on the line from line_start {self.line_start} to line_end "
                f"{self.line_end} m, boxes of {self.boxes.size} m with min_box_gap {self.min_box_gap} m between them, "
                f"each at least min_start_goal_distance {self.min_start_goal_distance} m from its goal "
                f"(goals {list(self.goals)}), movable one at a time onto the goals")
        return self


TaskConfig = Annotated[Union[ClothFoldConfig, DryClothConfig, ThreeBoxesConfig], Field(discriminator="task")]

_TASK_ADAPTER: TypeAdapter[Any] = TypeAdapter(TaskConfig)

TASK_NAMES = ("cloth_fold", "dry_cloth", "three_boxes")


_TASK_MODELS = {"cloth_fold": ClothFoldConfig, "dry_cloth": DryClothConfig, "three_boxes": ThreeBoxesConfig}


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_task_config(data: dict[str, Any]) -> ClothFoldConfig | DryClothConfig | ThreeBoxesConfig:
    """Validate a plain dict (``task`` picks the model) into a task config.

    Nested dicts merge into the task's own defaults, so ``{"task": "three_boxes", "pickers":
    {"speed": 0.5}}`` keeps ThreeBoxes' grasp radius, lift stagger and home.
    """
    model = _TASK_MODELS.get(data.get("task")) if isinstance(data, dict) else None
    if model is None:
        return _TASK_ADAPTER.validate_python(data)  # reports the bad or missing task name
    known = {k: v for k, v in model().model_dump().items() if k in data and isinstance(data[k], dict)}
    return model.model_validate(_deep_merge(known, data))


def default_task_config(task: str, **overrides: Any) -> ClothFoldConfig | DryClothConfig | ThreeBoxesConfig:
    """The default config of ``task`` with fields overridden (nested dicts merge into the defaults)."""
    return parse_task_config({"task": task, **overrides})


def measuring_config(task: str, resolution: int, override: dict[str, Any],
                     **fixed: Any) -> ClothFoldConfig | DryClothConfig | ThreeBoxesConfig:
    """The config the measuring tools (`workers.sim.measure`, `workers.sim.sensitivity`) run
    ``task`` in: its defaults with ``override`` merged in, the cloth at ``resolution`` (ThreeBoxes
    has none), and ``fixed`` on top."""
    extra = {**override, **fixed}
    cloth = override.get("cloth", {})
    if task != "three_boxes" and isinstance(cloth, dict):  # anything else is left for the validation to name
        extra["cloth"] = {**cloth, "resolution": resolution}
    return default_task_config(task, **extra)


def json_object(text: str) -> dict[str, Any]:
    """A command line's JSON object (an argparse ``type``: its ValueError becomes a usage error)."""
    value = json.loads(text)
    if not isinstance(value, dict):
        raise ValueError(f"expected a JSON object, got {type(value).__name__}")
    return value


def override_error(tasks: list[str], resolution: int, override: dict[str, Any]) -> str | None:
    """Why ``override`` does not make a valid config of every one of ``tasks`` (None: it does),
    so a measuring tool can refuse it before it simulates anything."""
    for task in tasks:
        try:
            measuring_config(task, resolution, override)
        except ValidationError as e:
            return f"--override does not fit {task}'s config: {e}"
    return None

"""One pick-and-place action of k pickers at once, simulated.

Sequence, all pickers in step: approach above the pick point and descend onto it; grasp the
nearest graspable (cloth particle or box) within the grasp radius; lift to the carry height;
carry over the place point; descend onto it (with ``release_on_contact``, each picker only
until what it holds touches something, and it lets go there); release; settle. A picker that
grasped nothing moves along the same path but holds nothing, so it changes nothing. If no
picker grasped anything the world is left exactly as it was (no physics step is taken).

Approach and descent are kinematic: the pickers have no collision geometry and hold nothing yet,
and the world is at rest after the previous action's settle, so simulating them would only
spend time. Lift, carry and descent with a load are simulated, each at its own configured speed (a
cloth lifted off the ground or carried through the air may go faster than one dragged over a
rail).
The grasp is a ``connect`` equality from the picker's mocap body to the grasped body, retargeted
at run time; the picker snaps onto the grasped body's origin so the constraint starts satisfied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import mujoco
import numpy as np

from workers.sim.config import PickerConfig
from workers.sim.physics import SimPhysics


class Graspables(Protocol):
    """What a task offers the pickers."""

    def grasp_candidates(self, physics: SimPhysics) -> tuple[np.ndarray, np.ndarray]:
        """Positions (M, 3) and body ids (M,) of what can be grasped."""

    def speeds(self, physics: SimPhysics) -> np.ndarray:
        """Every graspable's speed (M,), m/s (for settling)."""

    def grasp_patch(self, physics: SimPhysics, index: int) -> tuple[np.ndarray, np.ndarray]:
        """What a picker grasping candidate ``index`` holds besides it: body ids (P,) and their
        offsets from it (P, 3), m."""

    def carry_floor(self, starts: np.ndarray, places: np.ndarray) -> np.ndarray:
        """Per picker, the height its carry must clear going from start to place (the top of an
        obstacle its path crosses; 0 for none)."""


@dataclass(frozen=True)
class PickPlaceResult:
    grasped: tuple[int | None, ...]  # per picker, index into the grasp candidates (None: nothing)
    moving_steps: int  # physics steps while carrying
    settle_steps: int  # physics steps while settling

    @property
    def physics_steps(self) -> int:
        return self.moving_steps + self.settle_steps


def choose_grasps(candidates: np.ndarray, picks: np.ndarray, radius: float) -> list[int | None]:
    """For each pick point, the nearest candidate within ``radius`` (None when none)."""
    out: list[int | None] = []
    for p in picks:
        if len(candidates) == 0:
            out.append(None)
            continue
        dist = np.linalg.norm(candidates - p, axis=1)
        j = int(np.argmin(dist))
        out.append(j if dist[j] <= radius else None)
    return out


#: Points per axis of the square grid over the grasp disc that ``grasp_basin_centre`` averages:
#: 33 puts one every 4 mm across a 6 cm radius, finer than a 16x16 cloth's 2.7 cm spacing.
BASIN_SAMPLES = 33


def grasp_basin_centre(candidates: np.ndarray, index: int, radius: float) -> np.ndarray:
    """The middle of the picks that grasp candidate ``index``: the centroid of the points of the
    horizontal disc of ``radius`` around it (at its height) that lie nearer to it than to any
    other candidate. Every one of them has the same outcome, and a pick at their middle is as far
    as it can be from the edge where a pick grasps something else: for an isolated box that is
    the box, for a particle on a cloth's border it lies outside the cloth. The set is convex (a
    disc cut by half-planes), so its centroid grasps the same candidate.

    Only candidates within 2 ``radius`` of it can be nearer to a point of the disc, so only
    those are compared (an 80x80 cloth's 6,400 particles would take a 130 MB distance array)."""
    centre = candidates[index]
    rivals = candidates[np.linalg.norm(candidates - centre, axis=1) < 2.0 * radius]  # includes the candidate
    u = np.linspace(-radius, radius, BASIN_SAMPLES)
    dx, dy = (g.ravel() for g in np.meshgrid(u, u))
    disc = dx * dx + dy * dy <= radius * radius
    points = centre + np.stack([dx[disc], dy[disc], np.zeros(int(disc.sum()))], axis=1)
    own = np.linalg.norm(points - centre, axis=1)
    nearest_rival = np.linalg.norm(points[:, None, :] - rivals[None, :, :], axis=2).min(axis=1)
    return points[own <= nearest_rival].mean(axis=0)


def carry_waypoints(
    starts: np.ndarray, places: np.ndarray, lift: float, floor: np.ndarray | float = 0.0, stagger: float = 0.0
) -> list[np.ndarray]:
    """Waypoints (each (k, 3)): start, lifted, above the place point, place point.

    Picker i carries at max(its start, its place, its floor) + lift + i * stagger.
    """
    carry_z = np.maximum(np.maximum(starts[:, 2], places[:, 2]), floor) + lift
    carry_z = carry_z + stagger * np.arange(len(starts))
    lifted = starts.copy()
    lifted[:, 2] = carry_z
    above = places.copy()
    above[:, 2] = carry_z
    return [starts, lifted, above, places.copy()]


class PickAndPlace:
    """Runs pick-and-place actions on a physics with the task's graspables."""

    def __init__(self, cfg: PickerConfig, graspables: Graspables):
        self.cfg = cfg
        self.graspables = graspables
        #: Called after every physics step while the pickers carry (e.g. to record or check the
        #: motion); particle positions need ``mj_forward`` first.
        self.on_step: Callable[[SimPhysics], None] | None = None

    def __call__(self, physics: SimPhysics, picks: np.ndarray, places: np.ndarray) -> PickPlaceResult:
        picks = np.asarray(picks, dtype=float).reshape(-1, 3)
        places = np.asarray(places, dtype=float).reshape(-1, 3)
        k = physics.num_pickers
        assert picks.shape == (k, 3) and places.shape == (k, 3), (picks.shape, places.shape, k)

        grasped, starts, bodies = self.grasps(physics, picks)
        held = np.array([g is not None for g in grasped])
        if not held.any():
            physics.set_picker_positions(places)
            mujoco.mj_forward(physics.m, physics.d)
            return PickPlaceResult(tuple(grasped), 0, 0)

        physics.set_picker_positions(starts)
        for i, g in enumerate(grasped):
            if g is not None:
                physics.attach(i, int(bodies[g]), *self.graspables.grasp_patch(physics, g))
        mujoco.mj_forward(physics.m, physics.d)

        waypoints = carry_waypoints(
            starts,
            places,
            self.cfg.lift_height,
            self.graspables.carry_floor(starts, places),
            self.cfg.lift_stagger,
        )
        cfg = self.cfg
        start, lifted, above, place = waypoints
        moving = self._move(physics, start, lifted, held, cfg.lift_speed or cfg.speed)
        moving += self._move(physics, lifted, above, held, cfg.carry_speed or cfg.speed)
        set_down = None
        if cfg.release_on_contact:
            set_down = {i: int(bodies[g]) for i, g in enumerate(grasped) if g is not None}
        moving += self._move(physics, above, place, held, cfg.speed, set_down)
        physics.release_all()
        settle = self._settle(physics)
        mujoco.mj_forward(physics.m, physics.d)
        return PickPlaceResult(tuple(grasped), moving, settle)

    def grasps(self, physics: SimPhysics, picks: np.ndarray) -> tuple[list[int | None], np.ndarray, np.ndarray]:
        """What each pick point (k, 3) would grasp from the current state: per picker the index
        into the grasp candidates (None: nothing), where the picker starts its lift (on the
        grasped body's origin, else the pick point), and the candidates' body ids."""
        positions, bodies = self.graspables.grasp_candidates(physics)
        grasped = choose_grasps(positions, picks, self.cfg.grasp_radius)
        starts = np.array(picks, dtype=float, copy=True)
        for i, g in enumerate(grasped):
            if g is not None:
                starts[i] = positions[g]
        return grasped, starts, bodies

    def _move(self, physics: SimPhysics, a: np.ndarray, b: np.ndarray, held: np.ndarray, speed: float,
              set_down: dict[int, int] | None = None) -> int:
        """Move every picker from a to b in the same time, set by the longest loaded path at
        ``speed`` (m/s). With
        ``set_down`` (picker -> the body it holds), a picker stops and lets go as soon as its body
        touches anything, and the others go on; the move ends when every one has let go."""
        length = float(np.max(np.linalg.norm((b - a)[held], axis=1)))
        steps = math.ceil(length / (speed * physics.dt) - 1e-9)
        smooth = self.cfg.motion_profile == "smooth"
        holding = dict(set_down or {})
        stopped = np.zeros(len(a), dtype=bool)
        positions = a.copy()
        for s in range(1, steps + 1):
            u = s / steps
            if smooth:
                u = u * u * (3.0 - 2.0 * u)
            positions = np.where(stopped[:, None], positions, a + (b - a) * u)
            physics.set_picker_positions(positions)
            mujoco.mj_step(physics.m, physics.d)
            if self.on_step is not None:
                self.on_step(physics)
            touching = physics.bodies_in_contact() if holding else set()
            for i in [i for i, body in holding.items() if body in touching]:
                physics.release(i)
                stopped[i] = True
                del holding[i]
            if set_down and not holding:
                steps = s
                break
        # pickers whose own path was empty (or that carried nothing) still end at b
        physics.set_picker_positions(np.where(stopped[:, None], positions, b))
        return steps

    def _settled(self, physics: SimPhysics) -> bool:
        speeds = self.graspables.speeds(physics)
        q = self.cfg.settle_quantile
        speed = float(speeds.max()) if q >= 1.0 else float(np.quantile(speeds, q))
        return speed < self.cfg.settle_speed

    def _settle(self, physics: SimPhysics) -> int:
        max_steps = math.ceil(self.cfg.settle_time_max / physics.dt - 1e-9)
        every = self.cfg.settle_check_every
        done = 0
        while done < max_steps:
            n = min(every, max_steps - done)
            mujoco.mj_step(physics.m, physics.d, n)
            done += n
            if self._settled(physics):
                break
        return done

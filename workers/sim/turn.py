"""Logged cloth episodes turned about the vertical: more demonstrations of the same gesture.

A ClothFold episode turned about the vertical through its cloth's centre is the same episode in
a turned variant: the ground is flat and the same everywhere, and the fold quality is measured
between particles. The simulator would give it slightly different outcomes (pyramidal friction
cones have axes, and its map is rough: docs/results.md), so a turned episode keeps the rewards it
was logged with as a close estimate, not a simulated fact. DryCloth's rail and ThreeBoxes' line
fix a direction, so only tasks whose config says ``turnable`` are turned.

Where it helps: a policy that learned from 20 ClothFold demos turned its picks with the cloth by
only two thirds of the cloth's turn (docs/results.md, "A consistent gesture"). Turned copies show
it the same gesture at more angles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from workers.sim.env import PickPlaceEnv
from workers.sim.tasks.cloth import rotation_z
from workers.trajlog import Episode


def turn_points(points: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    """Points (..., 3) turned by ``degrees`` about the vertical through ``centre`` (x, y), the
    same turn the variants give the cloth."""
    origin = np.array([centre[0], centre[1], 0.0])
    return (np.asarray(points, dtype=np.float64) - origin) @ rotation_z(degrees).T + origin


def turned_episode(episode: Episode, env: PickPlaceEnv, degrees: float) -> Episode | None:
    """``episode`` turned by ``degrees`` about the vertical through its cloth's first centroid,
    its images drawn again by ``env``'s camera; None when a turned pick or place leaves the action
    bounds (clipping it would change what the episode did)."""
    if not env.task.cfg.turnable:
        raise ValueError(f"{env.task.cfg.task} episodes cannot be turned: its scene fixes a direction")
    if episode.particles is None or episode.pickers is None:
        raise ValueError(f"episode {episode.index} ({episode.source}) has no particles or pickers logged")
    space = env.action_space
    centre = np.asarray(episode.particles[0], dtype=np.float64)[:, :2].mean(axis=0)
    actions = []
    for action in episode.actions:
        picks, places = space.decode(action)
        picks, places = turn_points(picks, centre, degrees), turn_points(places, centre, degrees)
        if not (space.contains(picks).all() and space.contains(places).all()):
            return None
        actions.append(space.encode(picks, places))
    particles = turn_points(episode.particles, centre, degrees).astype(np.float32)
    pickers = turn_points(episode.pickers, centre, degrees).astype(np.float32)
    images = np.stack([env.render_state(p, k) for p, k in zip(particles, pickers)])
    objects = None if episode.objects is None else turn_points(episode.objects, centre, degrees).astype(np.float32)
    variant = dict(episode.variant)
    variant["cloth_rotation_deg"] = float(variant.get("cloth_rotation_deg", 0.0)) + degrees
    return dataclasses.replace(
        episode, actions=np.asarray(actions, dtype=episode.actions.dtype), particles=particles, pickers=pickers,
        images=images, objects=objects, variant=variant, infos=[dict(i, turned_deg=degrees) for i in episode.infos],
    )


def turned_copies(episodes: list[Episode], env: PickPlaceEnv, copies: int, max_degrees: float,
                  rng: np.random.Generator) -> list[Episode]:
    """``copies`` turned copies of each episode, each by an angle drawn uniformly within
    ±``max_degrees`` that keeps the cloth's turn inside the variants' range (±``rotation_deg``
    of the task config: a square cloth turned past 45° looks like one turned the other way, whose
    fold runs across); copies whose actions would leave the bounds are left out."""
    limit = env.task.cfg.rotation_deg
    out = []
    for episode in episodes:
        turn = float(episode.variant.get("cloth_rotation_deg", 0.0))
        low, high = max(-max_degrees, -limit - turn), min(max_degrees, limit - turn)
        for _ in range(copies):
            turned = turned_episode(episode, env, float(rng.uniform(low, high)))
            if turned is not None:
                out.append(turned)
    return out

"""How much of a dataset's score survives when its actions move by a few millimetres: each logged
episode is re-simulated from its variant with every pick and place point moved that far in a
random horizontal direction. A policy that imitates the dataset reproduces its actions only to
within some error; where a 1 mm move already costs the dataset part of its score, that part came
from the exact action (a planner that checked its candidates in the true simulator found it),
and no policy can learn it from images (docs/results.md sets the two side by side).

    .venv/bin/python -m workers.sim.robustness ARTIFACTS/stages/convert-*/episodes.mcap --mm 0 1 3 10

``--points pick`` or ``--points place`` moves only those: a pick moved a millimetre or two still
grasps the same particle, so on the cloth the loss comes from the places (docs/results.md).

The simulator is rebuilt from what an episode says (the task's default settings, the cloth's
resolution from its particle count, the episode's pickers and horizon), and the logged
performance is printed above the re-simulated rows. The simulator executes actions at the log's
float32 precision, so the row for 0 mm reproduces the log; a dataset made with other task
settings does not (compare the first two rows), nor does one logged before that rounding, whose
float64 actions the log had rounded (a DryCloth D_student: 0.641 re-simulated against 0.751).
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from workers.sim.config import default_task_config
from workers.sim.env import PickPlaceEnv, make_env
from workers.sim.variants import TaskVariant
from workers.trajlog import Episode, TrajectoryReader


#: Which of an action's points ``moved`` moves.
Points = Literal["both", "pick", "place"]
POINTS: tuple[Points, ...] = get_args(Points)


def moved(env: PickPlaceEnv, action: np.ndarray, distance: float, rng: np.random.Generator,
          points: Points = "both") -> np.ndarray:
    """``action`` with each of its pick and place points (or only its picks, or only its places)
    moved ``distance`` m horizontally, each in its own random direction (the heights stay)."""
    if points not in POINTS:
        raise ValueError(f"points must be one of {POINTS}, not {points!r}")
    k = env.num_pickers
    xyz = np.concatenate(env.action_space.decode(action))  # (2k, 3): picks, then places
    angles = rng.uniform(0.0, 2.0 * math.pi, len(xyz))
    is_pick = np.arange(2 * k) < k
    chosen = {"both": np.ones(2 * k, dtype=bool), "pick": is_pick, "place": ~is_pick}[points]
    xyz[chosen, 0] += distance * np.cos(angles[chosen])
    xyz[chosen, 1] += distance * np.sin(angles[chosen])
    return env.action_space.encode(xyz[:k], xyz[k:])


def replayed(env: PickPlaceEnv, episode: Episode, distance: float, rng: np.random.Generator,
             points: Points = "both") -> np.ndarray:
    """The normalized performance after each step (H,) of ``episode``'s actions, moved."""
    env.reset(TaskVariant.model_validate(episode.variant))
    out = []
    for action in np.asarray(episode.actions):
        env.step(moved(env, action, distance, rng, points) if distance else action)
        out.append(env.normalized_performance())
    return np.asarray(out)


def setting(episode: Episode) -> tuple[str, int, int, int | None]:
    """What an episode says of the simulator it ran in: task, pickers, horizon, cloth resolution
    (None for the boxes)."""
    resolution = None
    if episode.task != "three_boxes":
        if episode.particles is None:
            raise ValueError(f"episode {episode.index} logs no particles: its cloth's resolution is unknown")
        resolution = math.isqrt(episode.particles.shape[1])
        if resolution * resolution != episode.particles.shape[1]:
            raise ValueError(f"episode {episode.index}: {episode.particles.shape[1]} particles is not a square cloth")
    return episode.task, episode.num_pickers, episode.num_steps, resolution


def env_for(task: str, pickers: int, horizon: int, resolution: int | None, seed: int) -> PickPlaceEnv:
    """That simulator, with the task's default settings otherwise."""
    extra = {} if resolution is None else {"cloth": {"resolution": resolution}}
    cfg = default_task_config(task, horizon=horizon, camera={"render": False}, **extra)
    return make_env(cfg, pickers, seed=seed)


def robustness(episodes: Iterable[Episode], distances: Iterable[float], draws: int,
               seed: int = 0, points: Points = "both") -> dict[float, np.ndarray]:
    """Per distance (m) the normalized performance after each step, (episodes x draws, H), with
    ``points`` (see ``moved``) moved; the distance 0 replays each episode once."""
    episodes, distances = list(episodes), sorted(set(distances))
    if not episodes:
        raise ValueError("no episodes to replay")
    rng = np.random.default_rng(seed)
    out: dict[float, list[np.ndarray]] = {d: [] for d in distances}
    current, env = None, None
    try:
        for episode in episodes:
            this = setting(episode)
            if this != current:  # a dataset mixing settings gets a simulator per setting
                if env is not None:
                    env.close()
                current, env = this, env_for(*this, seed=episode.seed)
            for d in distances:
                out[d] += [replayed(env, episode, d, rng, points) for _ in range(draws if d else 1)]
    finally:
        if env is not None:
            env.close()
    return {d: np.stack(v) for d, v in out.items()}


def _row(label: str, perf: np.ndarray) -> str:
    return (f"| {label} | {' / '.join(f'{x:.3f}' for x in perf.mean(axis=0))} | "
            f"{perf[:, -1].mean():.3f} ± {perf[:, -1].std():.3f} | {len(perf)} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", type=Path, help="a dataset's episodes.mcap (e.g. the convert stage's)")
    ap.add_argument("--mm", type=float, nargs="+", default=[0.0, 1.0, 3.0, 10.0], help="distances the points move")
    ap.add_argument("--draws", type=int, default=4, help="random moves per episode and distance")
    ap.add_argument("--limit", type=int, help="only the first this many episodes")
    ap.add_argument("--points", choices=POINTS, default="both",
                    help="move every point, or only the picks, or only the places")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not args.episodes.is_file():
        ap.error(f"{args.episodes}: no such file")
    try:
        with TrajectoryReader(args.episodes) as reader:
            episodes = list(itertools.islice(reader.episodes(include_incomplete=False), args.limit))
        result = robustness(episodes, [mm / 1000 for mm in args.mm], args.draws, args.seed, args.points)
    except ValueError as e:
        ap.error(f"{args.episodes}: {e}")
    horizon = next(iter(result.values())).shape[1]
    print(f"| {args.points} moved | p-hat after steps {' / '.join(str(t + 1) for t in range(horizon))} | final: mean ± std | n |"
          f"  ({len(episodes)} episodes of {args.episodes})")
    print("| --- | --- | --- | --- |")
    print(_row("logged", np.stack([np.asarray(ep.normalized_performance, dtype=float) for ep in episodes])))
    for d, perf in result.items():
        print(_row(f"{1e3 * d:g} mm", perf), flush=True)

if __name__ == "__main__":
    main()

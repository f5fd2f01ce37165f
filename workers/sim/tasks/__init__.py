"""The three pick-and-place tasks, by config ``task`` name."""

from workers.sim.tasks.base import PickPlaceTask
from workers.sim.tasks.cloth_fold import ClothFold
from workers.sim.tasks.dry_cloth import DryCloth
from workers.sim.tasks.three_boxes import ThreeBoxes

TASKS: dict[str, type[PickPlaceTask]] = {"cloth_fold": ClothFold, "dry_cloth": DryCloth, "three_boxes": ThreeBoxes}

__all__ = ["TASKS", "ClothFold", "DryCloth", "PickPlaceTask", "ThreeBoxes"]

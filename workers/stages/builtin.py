"""Importing this module registers every built-in stage kind."""

from workers.stages import datagen, dynamics  # noqa: F401

"""Importing this module registers every built-in stage kind."""

from workers.stages import datagen  # noqa: F401

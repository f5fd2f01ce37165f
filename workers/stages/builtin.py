"""Importing this module registers every built-in stage kind."""

from workers.stages import convert, datagen, dynamics  # noqa: F401
from workers.stages import evaluate  # noqa: F401
from workers.stages import dmfd  # noqa: F401
from workers.stages import deploy  # noqa: F401

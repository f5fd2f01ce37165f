"""Built-in stage kinds register themselves here on import."""

from workers.stages import registry  # noqa: F401

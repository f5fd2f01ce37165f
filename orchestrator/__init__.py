"""The MAIL experiment service: configs, planning, state, bus, scheduling, CLI."""

__version__ = "0.1.0"

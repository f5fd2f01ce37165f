"""What can go wrong between a policy's action and the robot, each as its own exception type.

The deploy stage counts unreachable actions as a metric and stops on a lost driver, so the two
must be told apart without parsing messages; each carries the fields a report needs.
"""

from __future__ import annotations


def _where(action: int | None, waypoint: str | None) -> str:
    parts = []
    if action is not None:
        parts.append(f"action {action}")
    if waypoint is not None:
        parts.append(f"waypoint {waypoint!r}")
    return ", ".join(parts)


class PandaError(RuntimeError):
    """Base of every executor error."""


class UnreachableError(PandaError):
    """A pose the robot cannot reach within tolerance (nothing was sent to the robot).

    ``action`` is the action's index (None for a standalone pose), ``waypoint`` the waypoint's
    name, ``target`` the point in the task frame (or base frame for standalone poses), ``reason``
    the message without the action and waypoint.
    """

    def __init__(self, message: str, *, action: int | None = None, waypoint: str | None = None,
                 target: tuple[float, float, float] | None = None,
                 position_error: float | None = None, orientation_error_deg: float | None = None):
        self.action = action
        self.waypoint = waypoint
        self.target = target
        self.position_error = position_error
        self.orientation_error_deg = orientation_error_deg
        self.reason = message
        where = _where(action, waypoint)
        super().__init__(f"{where}: {message}" if where else message)


class LimitError(PandaError):
    """A planned trajectory leaves the joint or velocity limits (a planner bug, never sent)."""

    def __init__(self, message: str, *, action: int | None = None, waypoint: str | None = None):
        self.action = action
        self.waypoint = waypoint
        where = _where(action, waypoint)
        super().__init__(f"{where}: {message}" if where else message)


class _RobotError(PandaError):
    def __init__(self, message: str, *, robot: str, action: int | None = None, waypoint: str | None = None):
        self.robot = robot
        self.action = action
        self.waypoint = waypoint
        where = _where(action, waypoint)
        super().__init__(f"robot {robot!r}{' during ' + where if where else ''}: {message}")


class DriverTimeout(_RobotError):
    """The driver stopped answering; the executor has stopped and sends nothing more."""


class DriverError(_RobotError):
    """The driver answers, but what it reports is unsafe to continue from (e.g. tracking error)."""


class ExecutorStopped(PandaError):
    """The executor stopped after an error and refuses new motions until it is reset."""

"""Domain exceptions of kamambare.

Every error the package raises on purpose derives from :class:`KamambareError`
and carries an ``exit_code`` that the command line turns into the process's
exit status (no traceback is shown for these):

* 2 -- :class:`InputError`: bad input (missing file, malformed scenario,
  unknown key, wrong type, wrong shape, NaN).
* 3 -- :class:`InfeasibleError`: the request is well formed but cannot be met
  (unreachable target, joint or motor limits that no t_f rule satisfies).
* 4 -- :class:`NotConvergedError`: an iterative method did not converge.
* 5 -- :class:`RobotSourceError`: the robot's xacro source cannot be processed
  (malformed XML, an undefined property): ``kamambare urdf`` names the file and line.

Messages name *where* the problem is: file, key, stage, leg, joint, target and
the bound that is broken.  Context is given by keyword so that callers can add
it as the error travels up (see :meth:`KamambareError.within`).
"""

from __future__ import annotations


class KamambareError(Exception):
    """Base class of the project's own errors."""

    exit_code: int = 1

    def __init__(self, message: str, **context: object) -> None:
        self.message = message
        self.context = {k: v for k, v in context.items() if v is not None}
        super().__init__(self._render())

    def _render(self) -> str:
        if not self.context:
            return self.message
        where = ", ".join(f"{k} {v}" for k, v in self.context.items())
        return f"{where}: {self.message}"

    def within(self, **context: object) -> "KamambareError":
        """Return this error with more context (outer context first)."""
        merged = {k: v for k, v in context.items() if v is not None}
        merged.update(self.context)
        self.context = merged
        self.args = (self._render(),)
        return self

    def __str__(self) -> str:  # keep str() in step with within()
        return self._render()

    def __reduce__(self):  # type: ignore[no-untyped-def]
        # pickled whole (message and context apart), so that an error raised in a worker
        # process arrives in the parent as it was raised
        return (_rebuild, (type(self), self.message, dict(self.context)))


def _rebuild(cls: type, message: str, context: dict) -> KamambareError:
    return cls(message, **context)


class InputError(KamambareError, ValueError):
    """Malformed input: wrong type, shape, unit, unknown key, NaN, missing file."""

    exit_code = 2


class ScenarioError(InputError):
    """A scenario file that cannot be read or does not follow the format."""


class InfeasibleError(KamambareError):
    """A well-formed request that the robot cannot satisfy."""

    exit_code = 3


class UnreachableError(InfeasibleError):
    """A position target outside a leg's or the platform's workspace."""


class JointLimitError(InfeasibleError):
    """A joint angle outside its range."""


class ClosureError(InfeasibleError):
    """A configuration off the closure manifold of the gripping legs."""


class SingularityError(InfeasibleError):
    """A configuration at (or numerically at) a kinematic singularity."""


class LimitsError(InfeasibleError):
    """Motor current / voltage / position limits that no admissible t_f meets."""


class NotConvergedError(KamambareError):
    """An iterative method (fixed point, Newton, SQP) did not converge."""

    exit_code = 4


class RobotSourceError(KamambareError):
    """The robot description's source (the xacro file) cannot be processed: malformed XML,
    an undefined property or macro.  Its own code, apart from "the URDF is stale" (1)."""

    exit_code = 5

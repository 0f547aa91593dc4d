"""The exception hierarchy: one root, each subclass also a builtin.

Library code raises these; only :mod:`confaudit.cli` turns them into a one-line
message on stderr and exit status 2.
"""

from collections.abc import Callable


class ConfauditError(Exception):
    """Root of every error confaudit raises on purpose.

    Library code speaks of the problem, not of command-line flags: ``parameter`` names the
    argument the error is about (a keyword of the library call, e.g. ``sample_time``) and
    ``fix`` the argument that would resolve it (e.g. ``force``). ``str()`` puts them in
    library terms (``sample_time: must be positive``, ``... (set force)``); the command line
    puts its own flags in their place (``--sample-time: ...``, ``... (use --force)``).
    """

    def __init__(self, *args: object, parameter: str | None = None, fix: str | None = None):
        super().__init__(*args)
        self.parameter = parameter
        self.fix = fix

    @property
    def detail(self) -> str:
        """The message alone, without the parameter or the fix."""
        return super().__str__()

    def render(self, name: Callable[[str], str] = str, verb: str = "set") -> str:
        """The message with ``parameter`` and ``fix`` written by ``name`` (a flag, say)."""
        text = self.detail
        if self.parameter is not None:
            text = f"{name(self.parameter)}: {text}"
        if self.fix is not None:
            text += f" ({verb} {name(self.fix)})"
        return text

    def __str__(self) -> str:
        return self.render()


class ModelError(ConfauditError, ValueError):
    """A model file or model object is malformed (the message names the key)."""


class TheoryError(ConfauditError, ArithmeticError):
    """A matrix equation could not be solved to the required accuracy."""


class LogError(ConfauditError, ValueError):
    """A log cannot be read or does not hold what the command needs."""


class OutputError(ConfauditError, OSError):
    """An output file cannot be written (exists, directory missing, not writable)."""


class DefenceError(ConfauditError, ValueError):
    """The defence SDP is infeasible, not solved to optimality, or ill-posed."""


class ImportDataError(ConfauditError, ValueError):
    """An array file given to ``confaudit import`` is unusable."""


class IdentificationError(ConfauditError, ValueError):
    """The data do not determine the controller matrices."""


class RecordError(ConfauditError, ValueError):
    """A recording cannot be made as asked (steps, seed or start time out of range)."""


class ClusterError(ConfauditError, ConnectionError):
    """A compute cluster cannot be used (not installed, unreachable, malformed address)."""


class ArrayError(LogError):
    """Arrays given in place of a log (``confaudit.audit_arrays``) have the wrong shape or
    length, or hold no usable sample."""


class MissingDependencyError(ConfauditError, ImportError):
    """An optional dependency (a pip extra such as ``confaudit[control]``) is not installed."""

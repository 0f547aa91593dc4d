"""The exception hierarchy: one root, each subclass also a builtin.

Library code raises these; only :mod:`confaudit.cli` turns them into a one-line
message on stderr and exit status 2.
"""


class ConfauditError(Exception):
    """Root of every error confaudit raises on purpose."""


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

"""confaudit: can a listener on the sensor channel reconstruct the controller state?

The mathematics follows Umsonst and Sandberg, "On the confidentiality of controller
states under sensor attacks" (Sections 2-5).

The Python API (docs/api.md) is reached from here: :func:`load_model`, :func:`check`,
:func:`audit_log`, :func:`audit_arrays`, :func:`simulate`, :func:`record` and
:meth:`Model.from_statespace`. It is loaded on first use (PEP 562), so that
``import confaudit`` stays cheap for the command line, which imports it at every start.
"""

import importlib as _importlib
from types import ModuleType as _ModuleType

from confaudit._version import __version__
from confaudit.errors import ArrayError, ConfauditError, LogError, ModelError, TheoryError

#: ``typing.TYPE_CHECKING`` without importing ``typing`` (type checkers take it by its name).
TYPE_CHECKING = False

if TYPE_CHECKING:
    from confaudit.api import (
        audit_arrays,
        audit_log,
        check,
        load_model,
        record,
        simulate,
    )
    from confaudit.audit.core import AuditResult
    from confaudit.maths.theory import TheoryResult, Verdict
    from confaudit.model.records import Controller, Model, Plant

#: Where each lazily loaded name lives.
_LAZY = {
    "audit_arrays": "confaudit.api",
    "audit_log": "confaudit.api",
    "check": "confaudit.api",
    "load_model": "confaudit.api",
    "record": "confaudit.api",
    "simulate": "confaudit.api",
    "AuditResult": "confaudit.audit.core",
    "TheoryResult": "confaudit.maths.theory",
    "Verdict": "confaudit.maths.theory",
    "Controller": "confaudit.model.records",
    "Model": "confaudit.model.records",
    "Plant": "confaudit.model.records",
}

__all__ = [
    "ArrayError",
    "AuditResult",
    "ConfauditError",
    "Controller",
    "LogError",
    "Model",
    "ModelError",
    "Plant",
    "TheoryError",
    "TheoryResult",
    "Verdict",
    "__version__",
    "audit_arrays",
    "audit_log",
    "check",
    "load_model",
    "record",
    "simulate",
]


def __getattr__(name: str) -> object:
    """Import the API's module on first use of one of its names (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'confaudit' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    """The API and the subpackages already imported (not this module's helpers)."""
    loaded = {k for k, v in globals().items() if isinstance(v, _ModuleType) and k[0] != "_"}
    return sorted(set(__all__) | loaded)

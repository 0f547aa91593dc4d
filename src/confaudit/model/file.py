"""Model files (TOML, the contract of docs/model-file.md): parse, validate, write.

Parsing only: the mathematics of discretisation and of the observer-based
shorthand lives in :mod:`confaudit.model.records`. Every malformed file gets one
:class:`~confaudit.errors.ModelError` whose message names the key.
"""

from __future__ import annotations

import difflib
import importlib.resources
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import tomli_w

from confaudit import _atomic
from confaudit._files import read_regular
from confaudit._validate import FloatArray, as_matrix, as_vector
from confaudit.errors import ModelError
from confaudit.limits import MAX_MODEL_BYTES, check_model_bytes, check_sample_time
from confaudit.model.actuator_limits import parse_actuator_limits
from confaudit.model.pid import PID, Discretisation, error_feedback
from confaudit.model.records import Controller, Model, Plant, observer_based_controller, zoh
from confaudit.model.reference import Reference

_TOP_KEYS = ("name", "sample_time", "plant", "controller", "pid", "reference", "actuator_limits")
_PLANT_KEYS = ("A", "B", "C", "Sigma_w", "Sigma_v", "continuous", "outputs", "inputs")
_CONTROLLER_KEYS = ("A", "B", "C", "D", "K", "L", "Sigma_nu", "y_offset", "state_basis")
_PID_KEYS = ("Kp", "Ki", "Kd", "Tf", "N", "discretisation")
_REFERENCE_KEYS = ("E", "F", "A", "Sigma", "Sigma0")


def load_model(path: str | os.PathLike[str]) -> Model:
    """Read and validate the model file at ``path``."""
    p = Path(path)
    if not os.path.lexists(p):
        raise ModelError(f"{p}: model file not found")
    raw = read_regular(p, "model file", ModelError, max_bytes=MAX_MODEL_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ModelError(f"{p}: not a TOML model file (not UTF-8 text)") from None
    return loads_model(text, source=str(p))


def loads_model(text: str, source: str = "<model>") -> Model:
    """Parse and validate model-file ``text``; ``source`` prefixes syntax errors."""
    check_model_bytes(len(text), source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{source}: invalid TOML ({exc})") from None
    except RecursionError:
        # tomllib parses arrays and inline tables recursively: a hostile file nests deep
        raise ModelError(f"{source}: invalid TOML (arrays or tables nested too deep)") from None
    return model_from_mapping(doc)


def model_from_mapping(doc: Mapping[str, Any]) -> Model:
    """Build a :class:`Model` from an already parsed TOML document."""
    _reject_unknown(doc, _TOP_KEYS, "")
    if "sample_time" not in doc:
        raise ModelError("sample_time: missing (the sample period in seconds is required)")
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise ModelError("name: must be a string")
    plant = _plant(_table(doc, "plant"), doc["sample_time"]) if "plant" in doc else None
    pid_reference: tuple[FloatArray, FloatArray] | None = None
    if "pid" in doc:
        controller_table = _table(doc, "controller") if "controller" in doc else {}
        controller, pid_reference = _pid_controller(
            _table(doc, "pid"), controller_table, plant, doc["sample_time"]
        )
    elif "controller" not in doc:
        raise ModelError("controller: missing (the [controller] or [pid] table is required)")
    else:
        controller = _controller(_table(doc, "controller"), plant)
    reference = None
    if "reference" in doc:
        reference = _reference(_table(doc, "reference"), pid_reference)
    limits = None
    if "actuator_limits" in doc:
        limits = parse_actuator_limits(doc["actuator_limits"], controller.n_u)
    return Model(doc["sample_time"], controller, plant, name, reference, actuator_limits=limits)


def dumps_model(model: Model, header: str | None = None) -> str:
    """The canonical model file of ``model``: discrete time, controller as A, B, C, D.

    Floats are written with ``repr``, so loading the text gives back the same bits.
    """
    lines: list[str] = []
    if header:
        lines += [f"# {line}".rstrip() for line in header.splitlines()]
    if model.name is not None:
        lines.append(tomli_w.dumps({"name": model.name}).strip())
    lines.append(f"sample_time = {model.sample_time!r}")
    if model.plant is not None:
        p = model.plant
        lines += ["", "[plant]", "continuous = false"]
        for key in ("A", "B", "C", "Sigma_w", "Sigma_v"):
            lines.append(_matrix_toml(key, getattr(p, key)))
        for key in ("outputs", "inputs"):
            names = getattr(p, key)
            if names is not None:
                quoted = (tomli_w.dumps({"v": n})[4:].strip() for n in names)
                lines.append(f"{key} = [{', '.join(quoted)}]")
    c = model.controller
    lines += ["", "[controller]"]
    for key in ("A", "B", "C", "D", "Sigma_nu"):
        value = getattr(c, key)
        if value is not None:
            lines.append(_matrix_toml(key, value))
    if c.y_offset is not None:
        lines.append(f"y_offset = [{', '.join(repr(float(v)) for v in c.y_offset)}]")
    if c.state_basis != "model":
        lines.append(f'state_basis = "{c.state_basis}"')
    if model.actuator_limits is not None:
        lines += ["", *model.actuator_limits.to_toml_lines()]
    ref = model.reference
    if ref is not None:
        lines += ["", "[reference]"]
        for key in ("E", "F", "A", "Sigma", "Sigma0"):
            value = getattr(ref, key)
            if value is not None:
                lines.append(_matrix_toml(key, value))
    return "\n".join(lines) + "\n"


def save_model(
    model: Model, path: str | os.PathLike[str], header: str | None = None, *, force: bool = True
) -> None:
    """Write ``model`` to ``path`` atomically (see :func:`dumps_model`)."""
    _atomic.write_text(path, dumps_model(model, header), force=force)


def _matrix_toml(key: str, matrix: FloatArray) -> str:
    rows = ",\n".join("  [" + ", ".join(repr(float(v)) for v in row) + "]" for row in matrix)
    return f"{key} = [\n{rows},\n]"


def _table(doc: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = doc[key]
    if not isinstance(value, dict):
        raise ModelError(f"{key}: must be a table ([{key}])")
    return value


def _reject_unknown(table: Mapping[str, Any], allowed: tuple[str, ...], prefix: str) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
            raise ModelError(f"{prefix}{key}: unknown key{hint}")


def _require(table: Mapping[str, Any], key: str, prefix: str) -> Any:
    if key not in table:
        raise ModelError(f"{prefix}{key}: missing")
    return table[key]


def _plant(table: Mapping[str, Any], sample_time: Any) -> Plant:
    _reject_unknown(table, _PLANT_KEYS, "plant.")
    continuous = table.get("continuous", False)
    if not isinstance(continuous, bool):
        raise ModelError("plant.continuous: must be true or false")
    A = as_matrix(_require(table, "A", "plant."), "plant.A")
    n = A.shape[0]
    if A.shape[1] != n:
        raise ModelError(f"plant.A: must be square, got {A.shape[0]}x{A.shape[1]}")
    B = as_matrix(_require(table, "B", "plant."), "plant.B", n, None)
    C = as_matrix(_require(table, "C", "plant."), "plant.C", None, n)
    if continuous:
        # sample_time is validated by Model too; ZOH needs it before that.
        A, B = zoh(A, B, check_sample_time(sample_time))
    return Plant(
        A,
        B,
        C,
        _require(table, "Sigma_w", "plant."),
        _require(table, "Sigma_v", "plant."),
        outputs=table.get("outputs"),
        inputs=table.get("inputs"),
    )


def _controller(table: Mapping[str, Any], plant: Plant | None) -> Controller:
    _reject_unknown(table, _CONTROLLER_KEYS, "controller.")
    shorthand = [k for k in ("K", "L") if k in table]
    explicit = [k for k in ("A", "B", "C", "D") if k in table]
    sigma_nu = table.get("Sigma_nu")
    y_offset = table.get("y_offset")
    basis = table.get("state_basis", "model")
    if shorthand:
        if explicit:
            raise ModelError(
                f"controller.{shorthand[0]}: give either K and L or A, B, C, D, not both "
                f"(controller.{explicit[0]} is also set)"
            )
        for k in ("K", "L"):
            if k not in table:
                raise ModelError(f"controller.{k}: missing (the observer-based form needs K and L)")
        if plant is None:
            raise ModelError("controller.K: the observer-based form (K, L) needs a [plant] table")
        Ac, Bc, Cc, Dc = observer_based_controller(plant, table["K"], table["L"])
        return Controller(Ac, Bc, Cc, Dc, sigma_nu, y_offset, basis)
    Ac = as_matrix(_require(table, "A", "controller."), "controller.A")
    n_y = plant.n_y if plant is not None else None
    Bc = as_matrix(_require(table, "B", "controller."), "controller.B", Ac.shape[0], n_y)
    Cc_: FloatArray | None = None
    Dc_: FloatArray | None = None
    if "C" in table or "D" in table:
        n_u = plant.n_u if plant is not None else None
        if "C" not in table:
            raise ModelError("controller.C: missing (give both C and D, or neither)")
        Cc_ = as_matrix(table["C"], "controller.C", n_u, Ac.shape[0])
        if "D" not in table:
            raise ModelError("controller.D: missing (give both C and D, or neither)")
        Dc_ = as_matrix(table["D"], "controller.D", Cc_.shape[0], Bc.shape[1])
    return Controller(Ac, Bc, Cc_, Dc_, sigma_nu, y_offset, basis)


def _pid_controller(
    table: Mapping[str, Any],
    controller_table: Mapping[str, Any],
    plant: Plant | None,
    sample_time: Any,
) -> tuple[Controller, tuple[FloatArray, FloatArray]]:
    """The ``[pid]`` table as the controller of eq. (2) (:mod:`confaudit.model.pid`), and
    the ``(Er, Fr)`` of its setpoint ``r`` (the error is ``e = r - y``)."""
    _reject_unknown(table, _PID_KEYS, "pid.")
    _reject_unknown(controller_table, _CONTROLLER_KEYS, "controller.")
    for key in ("A", "B", "C", "D", "K", "L"):
        if key in controller_table:
            raise ModelError(
                f"controller.{key}: the controller is stated by [pid]; beside it "
                "[controller] holds only Sigma_nu, y_offset and state_basis"
            )
    ts = check_sample_time(sample_time)
    method = _require(table, "discretisation", "pid.")
    if not isinstance(method, str):
        raise ModelError("pid.discretisation: must be a string")
    m, p = _pid_shape(table, plant)
    kp, ki, kd = (_pid_gain(table.get(k, 0.0), f"pid.{k}", m, p) for k in ("Kp", "Ki", "Kd"))
    if "Tf" in table and "N" in table:
        raise ModelError("pid.N: give the derivative filter as Tf or as N = 1/Tf, not both")
    if "N" in table:
        n = _per_channel(table["N"], "pid.N", p)
        if np.any(n <= 0):
            raise ModelError("pid.N: the filter coefficient must be > 0 (Tf = 1/N)")
        tf = 1.0 / n
    else:
        tf = _per_channel(table.get("Tf", 0.0), "pid.Tf", p)
    pid = PID(kp, ki, kd, tf, cast(Discretisation, method))  # PID checks the method
    fb = error_feedback(pid, ts)
    controller = Controller(
        np.array(fb.A),
        -fb.B,
        np.array(fb.C),
        -fb.D,
        controller_table.get("Sigma_nu"),
        controller_table.get("y_offset"),
        controller_table.get("state_basis", "model"),
    )
    return controller, (fb.B, fb.D)


def _pid_shape(table: Mapping[str, Any], plant: Plant | None) -> tuple[int, int]:
    """``(m, p)`` of the gains: a matrix gain's shape, else a per-channel list's length,
    else the plant's (one loop per channel), else 1."""
    raw = [table[k] for k in ("Kp", "Ki", "Kd") if k in table]
    shape: tuple[int, int] | None = None
    for key in ("Kp", "Ki", "Kd"):
        v = table.get(key)
        if isinstance(v, list) and v and all(isinstance(row, list) for row in v):
            mat = as_matrix(v, f"pid.{key}")
            shape = (int(mat.shape[0]), int(mat.shape[1]))
            break
    if shape is None:
        flat = [v for v in raw if isinstance(v, list)]
        if flat:
            shape = (len(flat[0]), len(flat[0]))
        elif plant is not None:
            shape = (plant.n_u, plant.n_y)
        else:
            shape = (1, 1)
    if plant is not None and shape != (plant.n_u, plant.n_y):
        raise ModelError(
            f"pid.Kp: the gains are {shape[0]}x{shape[1]} but the plant has {plant.n_u} "
            f"inputs and {plant.n_y} outputs (gains are inputs x outputs)"
        )
    return shape


def _pid_gain(value: Any, key: str, m: int, p: int) -> FloatArray:
    """A number (every channel), a list (one gain per channel) or an ``m x p`` matrix."""
    if isinstance(value, list) and not all(isinstance(row, list) for row in value):
        if m != p:
            raise ModelError(f"{key}: a list of per-channel gains needs as many inputs as outputs")
        return np.diag(as_vector(value, key, p))
    if not isinstance(value, list):
        if m != p:
            raise ModelError(f"{key}: a single gain needs as many inputs as outputs")
        return float(as_vector(value, key, 1)[0]) * np.eye(p)
    return as_matrix(value, key, m, p)


def _per_channel(value: Any, key: str, p: int) -> FloatArray:
    """A number (every error channel) or ``p`` values."""
    if isinstance(value, list):
        return as_vector(value, key, p)
    return np.full(p, as_vector(value, key, 1)[0])


def _reference(
    table: Mapping[str, Any], pid_reference: tuple[FloatArray, FloatArray] | None
) -> Reference:
    """The ``[reference]`` table; with ``[pid]``, ``Er`` and ``Fr`` follow from it."""
    _reject_unknown(table, _REFERENCE_KEYS, "reference.")
    if pid_reference is not None:
        for key in ("E", "F"):
            if key in table:
                raise ModelError(
                    f"reference.{key}: with [pid] the reference is the setpoint of y "
                    "(e = r - y): Er and Fr follow from the gains"
                )
        E: FloatArray = pid_reference[0]
        F: FloatArray | None = pid_reference[1]
    else:
        E = as_matrix(_require(table, "E", "reference."), "reference.E")
        F = None if "F" not in table else as_matrix(table["F"], "reference.F", None, E.shape[1])
    return Reference(E, F, table.get("A"), table.get("Sigma"), table.get("Sigma0"))


def same_model(a: Model, b: Model) -> bool:
    """True when two models have bit-identical matrices, sample time and name."""
    if a.sample_time != b.sample_time or a.name != b.name:
        return False
    if a.controller.state_basis != b.controller.state_basis:
        return False
    pairs: list[tuple[Any, Any]] = []
    if (a.plant is None) != (b.plant is None):
        return False
    if a.plant is not None and b.plant is not None:
        pairs += [(getattr(a.plant, k), getattr(b.plant, k)) for k in _PLANT_KEYS[:5]]
        if (a.plant.outputs, a.plant.inputs) != (b.plant.outputs, b.plant.inputs):
            return False
    pairs += [
        (getattr(a.controller, k), getattr(b.controller, k))
        for k in ("A", "B", "C", "D", "Sigma_nu", "y_offset")
    ]
    la, lb = a.actuator_limits, b.actuator_limits
    if (la is None) != (lb is None):
        return False
    if (
        la is not None
        and lb is not None
        and not all(
            np.array_equal(x, y, equal_nan=True)
            for x, y in ((la.lower, lb.lower), (la.upper, lb.upper))
        )
    ):
        return False
    if (a.reference is None) != (b.reference is None):
        return False
    if a.reference is not None and b.reference is not None:
        pairs += [
            (getattr(a.reference, k), getattr(b.reference, k))
            for k in ("E", "F", "A", "Sigma", "Sigma0")
        ]
    for x, y in pairs:
        if (x is None) != (y is None):
            return False
        if x is not None and not np.array_equal(x, y):
            return False
    return True


BUNDLED_MODELS = ("three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml")


def bundled_model_path(name: str) -> Path:
    """Path of a bundled model (``three-tank-KS.toml`` etc.; ``.toml`` may be left out)."""
    file = name if name.endswith(".toml") else f"{name}.toml"
    if file not in BUNDLED_MODELS:
        raise ModelError(f"{name}: no such bundled model (have {', '.join(BUNDLED_MODELS)})")
    return Path(str(importlib.resources.files("confaudit.model") / "bundled" / file))


def resolve_model_path(arg: str | os.PathLike[str]) -> Path:
    """``arg`` itself when it exists, else the bundled model of that name.

    Raises
    ------
    ModelError
        ``arg`` is no path or name (``None``, a number, ``bytes``, a list).
    """
    if not isinstance(arg, str | os.PathLike) or not isinstance(os.fspath(arg), str):
        raise ModelError(
            f"expected a model file or a bundled model's name, got {type(arg).__name__}",
            parameter="model",
        )
    p = Path(arg)
    # os.path.lexists, not Path.exists: it answers False for a name the OS refuses
    if os.path.lexists(p) or (
        p.name not in BUNDLED_MODELS and f"{p.name}.toml" not in BUNDLED_MODELS
    ):
        return p
    return bundled_model_path(p.name)


def open_model(name_or_path: str | os.PathLike[str]) -> tuple[Model, Path]:
    """The model a user names (a file, or a bundled name such as ``three-tank-KS``) and the
    file it was read from."""
    path = resolve_model_path(name_or_path)
    return load_model(path), path

"""The model of a control loop: plant and controller records, the model file, the bundled
three-tank models of the paper's Section 5.

``records`` holds the frozen dataclasses (paper Section 2.1), ``file`` the TOML format of
the contract (``docs/model-file.md``), ``statespace`` how python-control or scipy systems and
plain arrays are read (``Model.from_statespace``), ``threetank`` how the bundled files are
derived.
"""

from confaudit.model.file import (
    BUNDLED_MODELS,
    bundled_model_path,
    dumps_model,
    load_model,
    loads_model,
    open_model,
    resolve_model_path,
    same_model,
    save_model,
)
from confaudit.model.records import (
    Controller,
    Model,
    Plant,
    observer_based_controller,
    zoh,
)

__all__ = [
    "BUNDLED_MODELS",
    "Controller",
    "Model",
    "Plant",
    "bundled_model_path",
    "dumps_model",
    "load_model",
    "loads_model",
    "observer_based_controller",
    "open_model",
    "resolve_model_path",
    "same_model",
    "save_model",
    "zoh",
]

"""confaudit: can a listener on the sensor channel reconstruct the controller state?

The mathematics follows Umsonst and Sandberg, "On the confidentiality of controller
states under sensor attacks" (Sections 2-5).
"""

from confaudit.errors import ConfauditError

__version__ = "0.1.0"

__all__ = ["ConfauditError", "__version__"]

"""confaudit: can a listener on the sensor channel reconstruct the controller state?

The mathematics follows Umsonst and Sandberg, "On the confidentiality of controller
states under sensor attacks" (Sections 2-5).
"""

from confaudit._version import __version__
from confaudit.errors import ConfauditError

__all__ = ["ConfauditError", "__version__"]

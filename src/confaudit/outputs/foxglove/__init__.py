"""An audit for Foxglove: its traces as an MCAP file (:mod:`.write`, channels in
:mod:`.channels`) and a layout with the ``.rrd`` blueprint's plots (:mod:`.layout`).
"""

from confaudit.outputs.foxglove.layout import foxglove_layout, write_foxglove_layout
from confaudit.outputs.foxglove.write import write_audit_mcap

__all__ = [
    "foxglove_layout",
    "write_audit_mcap",
    "write_foxglove_layout",
]

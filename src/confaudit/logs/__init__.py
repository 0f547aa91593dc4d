"""Logs: the formats read (:mod:`.sources`: MCAP, ROS 1 and ROS 2 bags, array files, one
table), the reader onto the sample grid (:mod:`.read`; the streaming reader of MCAP files,
:mod:`.stream`; salvage of damaged files), the channel encodings (:mod:`.schemas`) and the
writer (:mod:`.write`).

The layout is pinned in docs/log-layout.md.
The submodules are imported explicitly (``from confaudit.logs.write import write_log``) so
that reading a log never pulls in the simulation.
"""

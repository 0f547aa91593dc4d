"""MCAP logs: the channel encodings (:mod:`.schemas`) and the writer (:mod:`.write`).

The layout is pinned in LOG_LAYOUT.md (DESIGN.md, "Log layout written by record"). The
submodules are imported explicitly (``from confaudit.logs.write import record``) so that
reading a log never pulls in the simulation.
"""

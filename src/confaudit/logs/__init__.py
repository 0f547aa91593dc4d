"""MCAP logs: the channel encodings (:mod:`.schemas`), the writer (:mod:`.write`) and the
reader (:mod:`.read`: fast path, library fallback, salvage of damaged files).

The layout is pinned in docs/log-layout.md.
The submodules are imported explicitly (``from confaudit.logs.write import write_log``) so
that reading a log never pulls in the simulation.
"""

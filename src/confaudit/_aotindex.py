"""The index of the kernels compiled ahead of time (``_aot.json``, :mod:`confaudit._aotbuild`).

Read without numpy, so that ``confaudit --version`` can say which kernels run: the index
names the extension modules, their exports, and the SHA-256 of every source file of the
package when they were built; a build of other sources is stale (an edit retires it).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Any

#: The index the build writes beside the package.
INDEX = Path(__file__).with_name("_aot.json")
#: The environment variable that turns the ahead-of-time modules off (value ``jit``).
ENV = "CONFAUDIT_KERNELS"


def file_digest(path: Path) -> str:
    """SHA-256 of a file, as the build records it."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cpu_signature() -> str:
    """The processor the kernels are compiled for: its architecture and (Linux) the
    instruction-set flags the kernel reports, hashed. The build targets the host CPU, so a
    build moved to another processor (a copied environment) must not run there."""
    flags = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            flags = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    text = f"{os.uname().machine} {' '.join(sorted(flags.partition(':')[2].split()))}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_index(index: Path) -> tuple[dict[str, Any] | None, str]:
    """The index if it may be used, else ``None``; and why, in a few words."""
    if os.environ.get(ENV, "") == "jit":
        return None, f"{ENV}=jit"
    if not index.is_file():
        return None, "not built (make builds them)"
    try:
        doc = json.loads(index.read_text())
        if "unavailable" in doc:
            return None, f"the build compiled nothing: {doc['unavailable']}"
        if doc.get("cpu") != cpu_signature():
            return None, "built for another processor"
        for rel, digest in doc["sources"].items():
            if file_digest(index.parent / rel) != digest:
                return None, f"built from other sources ({rel} has changed since)"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return None, f"unreadable index ({type(exc).__name__})"
    return doc, "current"


@functools.cache
def status() -> str:
    """One line: which way the kernels run (``confaudit --version``)."""
    doc, why = read_index(INDEX)
    if doc is None:
        return f"numba's JIT (not compiled ahead of time: {why})"
    return f"compiled ahead of time ({len(doc['exports'])} signatures), else numba's JIT"

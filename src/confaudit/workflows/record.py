"""``confaudit record``: simulate the closed loop and write it as an MCAP log, atomically.

The simulation (:mod:`confaudit.maths.simulate`) and the writer (:mod:`confaudit.logs.write`)
meet here, so that neither layer needs the other.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from confaudit._atomic import atomic_path, check_writable
from confaudit.errors import ConfauditError, ModelError, OutputError
from confaudit.limits import check_disk_space, check_seed, check_steps
from confaudit.logs.schemas import Encoding
from confaudit.logs.write import WriteResult, bytes_bound, check_t0, write_log
from confaudit.maths.simulate import DEFAULT_BLOCK_SIZE, Backend, loop_matrices, simulate_blocks
from confaudit.model.records import Model


def record(
    model: Model,
    target: str | os.PathLike[str],
    *,
    steps: int,
    seed: int = 0,
    encoding: Encoding = Encoding.PROTOBUF,
    t0_ns: int = 0,
    force: bool = False,
    should_stop: Callable[[], bool] | None = None,
    on_block: Callable[[int], None] | None = None,
    block_size: int = DEFAULT_BLOCK_SIZE,
    backend: Backend = "numba",
) -> WriteResult:
    """Simulate ``model`` for ``steps`` samples and write the log to ``target`` atomically.

    The log is written under a temporary name beside ``target``, synced, and renamed when
    complete (also after a stop request, with the samples so far), so ``target`` never
    holds a partial file. Refuses an existing ``target`` unless ``force``.

    Raises
    ------
    ModelError
        The model cannot be simulated (no plant, no actuator map, unstable closed loop).
    RecordError
        ``steps``, ``seed`` or ``t0_ns`` out of range.
    OutputError
        ``target`` exists (without ``force``), its directory is missing or not writable,
        its filesystem has less free space than the log will need
        (:func:`~confaudit.logs.write.bytes_bound`), or writing failed.
    """
    check_steps(steps)
    check_seed(seed)
    check_t0(t0_ns, steps, model.sample_time)
    try:
        matrices = loop_matrices(model)
    except np.linalg.LinAlgError as exc:
        raise ModelError(f"the model cannot be simulated ({exc})") from None
    check_writable(Path(target), force=force)
    c, p = model.controller, model.plant
    widths = (p.n_y, p.n_u, p.n_x, c.n_c) if p is not None else (c.n_y, c.n_c)
    parent = Path(target).parent if str(Path(target).parent) else Path(".")
    check_disk_space(
        parent,
        bytes_bound(steps, widths, encoding),
        f"{target}: a log of {steps} samples ({encoding.value})",
    )
    try:
        with atomic_path(Path(target), force=force) as tmp, open(tmp, "wb") as fh:
            result = write_log(
                fh,
                model,
                simulate_blocks(matrices, steps, seed, block_size=block_size, backend=backend),
                steps=steps,
                seed=seed,
                encoding=encoding,
                t0_ns=t0_ns,
                should_stop=should_stop,
                on_block=on_block,
            )
            fh.flush()
            os.fsync(fh.fileno())
    except ConfauditError:
        raise
    except np.linalg.LinAlgError as exc:
        raise ModelError(f"the model cannot be simulated ({exc})") from None
    except OSError as exc:
        # The directory refused the temporary file, or the disk filled up: the
        # temporary file is gone and the target untouched.
        raise OutputError(f"{target}: cannot write the log ({exc.strerror or exc})") from None
    return result

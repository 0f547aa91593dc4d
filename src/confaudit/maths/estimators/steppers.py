"""The estimators as steppers: one state each, stepped over a block of samples at a time.

:func:`steppers` gives, for a model, one :class:`Stepper` per estimator; each holds its
state (:class:`~confaudit.maths.estimators._replay_kernels.PredictorState`, the replica's
estimate) and :meth:`Stepper.step` replays the next block of measurements, returning
that block's outputs (:class:`BlockOutputs`) and leaving the state at the block's end.
Replaying a log in blocks gives bit for bit what replaying it at once gives
(tests/test_estimator_blocks.py), so :func:`confaudit.maths.estimators.replay.run_estimators`
is one block, and the streaming audit any number of them. A further estimator plugs in
as a further :class:`Stepper`, made by its entry in
:mod:`confaudit.maths.estimators.registry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from confaudit._validate import BoolArray, FloatArray
from confaudit.maths import _interruptible
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.estimators import _replay_kernels as kernels
from confaudit.maths.estimators._replay_numpy import predictor_numpy, replica_numpy
from confaudit.maths.riccati import Backend
from confaudit.maths.theory import observer_gain
from confaudit.model.records import Controller


@dataclass(frozen=True, eq=False)
class BlockOutputs:
    """What an estimator gives for samples ``k0 .. k0 + b - 1``.

    ``xc_hat`` always (``b x n_c``); a predictor also ``z`` (``b x n_z``, whose
    controller block ``xc_hat`` is a view of), the innovation, its covariance, the NIS,
    ``diag Sc(k)``, whether the gain was constant, and the covariances when stored.
    A stepper whose missing samples are not ``y``'s (the tapped attacker's: a tapped value
    not finite) gives its own ``missing``; its NIS's degrees of freedom per sample, when
    they vary, are ``dof``.
    """

    k0: int
    xc_hat: FloatArray
    z: FloatArray | None = None
    innovation: FloatArray | None = None
    innovation_cov: FloatArray | None = None
    nis: FloatArray | None = None
    sigma_c_diag: FloatArray | None = None
    gain_constant: BoolArray | None = None
    covariance: FloatArray | None = None
    missing: BoolArray | None = None
    dof: FloatArray | None = None

    @property
    def rows(self) -> int:
        return int(self.xc_hat.shape[0])


class Stepper(Protocol):
    """One estimator's state and its step over a block (see module docstring)."""

    @property
    def name(self) -> str: ...

    @property
    def predictor(self) -> bool: ...

    #: Samples by which the outputs may lag the block (the fixed-lag smoother's ``L``).
    delay: int

    def step(
        self,
        y: FloatArray,
        missing: BoolArray,
        *,
        reuse: bool = False,
        u: FloatArray | None = None,
        last: bool = False,
    ) -> BlockOutputs:
        """The block's outputs; with ``reuse`` in arrays the next step overwrites (and
        without a predictor's innovation covariance and frozen flags). ``u``: the block's
        actuator rows, for a stepper that reads them; ``last``: the log ends with this
        block (a delayed stepper hands on every output it still holds)."""
        ...


def _buffer(store: dict[str, np.ndarray], key: str, shape: tuple[int, ...], dtype: Any) -> Any:
    """``store[key]`` grown to at least ``shape[0]`` rows, its first ``shape[0]`` rows."""
    a = store.get(key)
    if a is None or a.shape[0] < shape[0] or a.shape[1:] != shape[1:]:
        a = store[key] = np.empty(shape, dtype=dtype)
    return a[: shape[0]]


def controller_offset(ctrl: Controller) -> FloatArray:
    """The operating point ``y_offset`` the controller subtracts (zero without one)."""
    return np.zeros(ctrl.n_y) if ctrl.y_offset is None else np.array(ctrl.y_offset)


class ReplicaStepper:
    """``xc^(k+1) = Ac xc^(k) + Bc (y(k) - y_offset)``, from ``xc^(0) = 0``; ``name`` is
    the registry's (:mod:`confaudit.maths.estimators.registry`)."""

    predictor = False
    delay = 0

    def __init__(self, ctrl: Controller, backend: Backend = "numba", *, name: str) -> None:
        self.name = name
        self.Ac, self.Bc = np.array(ctrl.A), np.array(ctrl.B)
        self.offset = controller_offset(ctrl)
        self.state = np.zeros(ctrl.n_c)
        self.engine = kernels.replica if backend == "numba" else replica_numpy
        self.k = 0
        self.buffers: dict[str, np.ndarray] = {}

    def step(
        self,
        y: FloatArray,
        missing: BoolArray,
        *,
        reuse: bool = False,
        u: FloatArray | None = None,
        last: bool = False,
    ) -> BlockOutputs:
        shape = (y.shape[0], self.Ac.shape[0])
        out = _buffer(self.buffers, "xc", shape, np.float64) if reuse else np.empty(shape)
        _interruptible.call(self.engine, self.Ac, self.Bc, y, self.offset, missing, out, self.state)
        k0, self.k = self.k, self.k + y.shape[0]
        return BlockOutputs(k0, out)


class PredictorStepper:
    """The optimal predictor (``optimal``: the kalman) or Theorem 2's observer over the
    closed loop ``cl``; ``name`` is the registry's."""

    def __init__(
        self,
        name: str,
        cl: ClosedLoop,
        ctrl: Controller,
        backend: Backend = "numba",
        *,
        optimal: bool,
        rtol: float,
        patience: int,
        singular_pivot: float,
        store_covariance: bool = False,
    ) -> None:
        assert cl.Sigma0 is not None
        self.name = name
        self.predictor = True
        self.delay = 0
        if optimal:
            gain = np.zeros((cl.n_z, cl.n_y))
        else:
            Lz = observer_gain(cl)
            assert Lz is not None
            gain = np.array(Lz)
        self.cl = cl
        self.system = kernels.PredictorSystem(
            Az=np.array(cl.Az),
            SRinv=np.array(cl.SRinv),
            Cz=np.array(cl.Cz),
            Q=np.array(cl.Q),
            R=np.array(cl.R),
            Az_prime=np.array(cl.Az_prime),
            Q_prime=np.array(cl.Q_prime),
            fixed_gain=gain,
            optimal=optimal,
        )
        blk = cl.controller_block
        self.block = blk
        self.rule = kernels.PredictorRule(
            int(blk.start), int(blk.stop), float(rtol), int(patience), float(singular_pivot)
        )
        self.state = kernels.predictor_state(np.array(cl.Sigma0), cl.n_y, optimal)
        self.offset = controller_offset(ctrl)
        self.store_covariance = store_covariance
        self.engine = kernels.predictor if backend == "numba" else predictor_numpy
        self.buffers: dict[str, np.ndarray] = {}

    def step(
        self,
        y: FloatArray,
        missing: BoolArray,
        *,
        reuse: bool = False,
        u: FloatArray | None = None,
        last: bool = False,
    ) -> BlockOutputs:
        cl, b = self.cl, y.shape[0]
        n, m = cl.n_z, cl.n_y
        store = self.buffers

        def new(key: str, shape: tuple[int, ...], dtype: Any = np.float64) -> Any:
            if reuse:
                return _buffer(store, key, shape, dtype)
            return np.empty(shape, dtype=dtype)

        out = kernels.PredictorOutputs(
            z=new("z", (b, n)),
            r=new("r", (b, m)),
            # a reused replay (the streaming audit) keeps neither Sy nor the frozen flags
            Sy=new("Sy", (0 if reuse else b, m, m)),
            nis=new("nis", (b,)),
            diag=new("diag", (b, cl.n_c)),
            const=new("const", (0 if reuse else b,), np.bool_),
            cov=new("cov", (b if self.store_covariance else 0, n, n)),
        )
        k0 = int(self.state.flags[kernels.K0])
        # a long block (a whole log in memory) must not hold off a stop signal
        _interruptible.call(
            self.engine, self.system, self.rule, self.state, y, self.offset, missing, out
        )
        return BlockOutputs(
            k0,
            out.z[:, self.block],
            out.z,
            out.r,
            None if reuse else out.Sy,
            out.nis,
            out.diag,
            None if reuse else out.const,
            out.cov if self.store_covariance else None,
        )

    @property
    def converged_at(self) -> int | None:
        """First ``k`` at which ``Sigma`` froze so far, or ``None``."""
        k = int(self.state.flags[kernels.FIRST_FROZEN])
        return None if k < 0 else k

    @property
    def final_covariance(self) -> FloatArray:
        """``Sigma`` after the last sample stepped."""
        return self.state.S

    @property
    def gain(self) -> FloatArray:
        """The gain used last."""
        return self.state.K

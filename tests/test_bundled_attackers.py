"""The facts of the tapped attacker about the bundled three-tank models, recomputed (not
pasted).

"Actuator 2" is index 1 (0-based); the smoother's lag ``L`` means data
``m(0..k+L)`` (``L = 0`` is the filter). The defended K_S is designed by
:func:`confaudit.maths.defence.design.design` as the demo does.
"""

from __future__ import annotations

import pytest

from confaudit.maths.access import Access, Estimate
from confaudit.maths.attackers import ZERO_RTOL, Attackers
from confaudit.maths.defence.design import DefenceOptions, design
from confaudit.maths.exposure import exposure
from confaudit.maths.theory import Convergence, Verdict

BOTH = (0, 1)


@pytest.fixture(scope="module")
def defended(model_ks):
    return {g: design(model_ks, DefenceOptions(gamma_p=g)).model for g in (0.1, 10.0)}


@pytest.mark.parametrize("actuator", [0, 1])
def test_one_actuator_tap_breaks_the_unstable_controller(model_ku, model_ki, actuator) -> None:
    ku = Attackers(model_ku).judge(Access(BOTH, (actuator,)), store_diag=True)
    assert ku.verdict is Verdict.LEAKS
    assert ku.sequence is not None
    assert abs(ku.sequence.trace_c[min(10, ku.sequence.trace_c.shape[0] - 1)]) < 1e-12
    assert Attackers(model_ku).paper.verdict is Verdict.CONFIDENTIAL  # the paper's attacker
    ki = Attackers(model_ki).judge(Access(BOTH, (actuator,)))
    assert ki.verdict is Verdict.LEAKS and ki.convergence is Convergence.EXPONENTIAL
    assert Attackers(model_ki).paper.verdict is Verdict.LEAKS_SLOWLY


def test_noise_injection_against_taps_and_filters(defended) -> None:
    judge = Attackers(defended[10.0])
    none = judge.judge(Access(BOTH))
    assert none.attacker_error_trace == pytest.approx(10.0, abs=0.02)
    for taps in ((0,), (1,), BOTH):
        r = judge.judge(Access(BOTH, taps))
        # expected "between 9.6 and 10": 9.585 with actuator 2 tapped (9.6 to 2 digits)
        assert 9.55 < r.attacker_error_trace < 10.05, (taps, r.attacker_error_trace)
        assert r.verdict is Verdict.CONFIDENTIAL
    filt2 = judge.judge(Access(BOTH, (1,), Estimate.FILTER))
    assert 3e-5 < filt2.attacker_error_trace < 7e-5  # "about 5e-5"
    assert filt2.verdict is Verdict.PARTIAL
    both = judge.judge(Access(BOTH, BOTH, Estimate.FILTER))
    assert both.attacker_error_trace <= ZERO_RTOL * both.prior_trace  # rounding
    assert both.verdict is Verdict.LEAKS
    smooth = judge.judge(Access(BOTH, (), Estimate.SMOOTHER, 50))
    assert smooth.attacker_error_trace == pytest.approx(10.0, abs=0.1)  # "near 10"


@pytest.mark.parametrize(
    ("lag", "low", "high"), [(1, 0.33, 0.34), (5, 0.0125, 0.0135), (20, 3e-8, 3e-7)]
)
def test_the_recording_reconstructs_the_unstable_controller(model_ku, lag, low, high) -> None:
    r = Attackers(model_ku).judge(Access(BOTH, (), Estimate.SMOOTHER, lag))
    assert low < r.attacker_error_trace < high


def test_every_sensor_is_needed_for_a_predictor_leak(
    model_ks, model_ku, model_ki, defended
) -> None:
    """True for the paper's predictor on all five models; not for the filter, which on
    K_S leaks from the two actuator rows alone (u(k) = Cc xc(k), no sensor)."""
    for model in (model_ks, model_ku, model_ki, *defended.values()):
        exp = exposure(model, Estimate.PREDICTOR)
        for key in exp.minimal_leaking:
            assert key[0] == BOTH, (model.name, key)
    filt = exposure(model_ks, Estimate.FILTER)
    assert ((), BOTH) in filt.minimal_leaking
    assert filt.row((), BOTH).verdict is Verdict.LEAKS

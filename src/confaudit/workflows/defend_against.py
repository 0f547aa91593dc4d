"""``confaudit defend --against``: design against a chosen attacker, or say why none helps.

The certificate (:func:`confaudit.maths.defence.tapped.certificate`) is decided first.
When no controller-state noise can help, the options that do are computed instead: the
minimal protect sets of :func:`confaudit.maths.exposure.exposure` for this kind of
attacker, and the actuator noise ``u + eta`` designed by the same SDP (on top of any
``Sigma_nu`` the model already has).
"""

from __future__ import annotations

from confaudit.errors import DefenceError
from confaudit.maths.access import Access
from confaudit.maths.defence.against import AgainstRun, design_against, sweep_against
from confaudit.maths.defence.design import DefenceOptions, base_model
from confaudit.maths.defence.sdp import Objective
from confaudit.maths.defence.tapped import Noise, base_tap_model, certificate
from confaudit.maths.exposure import exposure
from confaudit.model.records import Model


def run_against(
    model: Model,
    access: Access,
    options: DefenceOptions,
    noise: Noise = Noise.CONTROLLER,
    objective: Objective | None = None,
    gammas: list[float] | None = None,
    *,
    design: bool = True,
) -> AgainstRun:
    """The certificate, then the design at ``options.gamma_p`` (if ``design``) and the
    trade-off curve over ``gammas``; with the certificate, the remaining options."""
    base = model if noise is Noise.ACTUATOR else base_model(model, options.existing)
    cert = certificate(base_tap_model(base, access))
    if noise is Noise.CONTROLLER and cert.applies:
        ex = exposure(base, access.estimate, access.lag, options.theory, workers=1)
        option, refusal = None, None
        try:
            option = design_against(model, options, access, Noise.ACTUATOR, objective)
        except DefenceError as exc:
            refusal = exc.detail
        return AgainstRun(access, cert, None, ex.minimal_protect, option, refusal)
    result = design_against(model, options, access, noise, objective) if design else None
    curve = sweep_against(model, gammas, options, access, noise, objective) if gammas else []
    return AgainstRun(access, cert, result, sweep=curve)

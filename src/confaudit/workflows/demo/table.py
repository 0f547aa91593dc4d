"""The paper's Section 5 numbers beside ours (the table of ``confaudit demo``).

Spectra come from the bundled models (observer-based controllers: ``Ac = A - B K - L C``,
``Bc = L``, ``Cc = -K``, so ``A - B K = A + B Cc`` and ``A - L C = A - Bc C``), each
eigenvalue paired with the nearest printed one and rounded to the digits the paper
prints. The verdict and defence rows hold what Sections 5.2-5.3 state in words against
our verdicts, the defence design (:mod:`confaudit.maths.defence.design`) and what the recorded logs
show (:mod:`confaudit.maths.defence.expect` gives the error bars). No files are touched here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit.maths.defence.design import DefenceResult
from confaudit.maths.defence.expect import log_expectations
from confaudit.maths.estimators.registry import KALMAN
from confaudit.model.records import Model
from confaudit.outputs._format import num

#: Spectra printed in Section 5 (K_S, A - L C: the poles placed), as printed.
PAPER_SPECTRA: dict[str, tuple[str, ...]] = {
    "eig(A − L C)": ("0.1", "0.2", "0.3"),
    "eig(A − B K_S)": ("0.4", "0.5", "0.6"),
    "eig(A − B K_U − L C)": ("1.5", "-0.5175", "-0.1066"),
    "eig(A − B K_U)": ("0.6275", "0.4272+0.6456j", "0.4272-0.6456j"),
    "eig(A − B K_I − L C)": ("1", "-0.2227", "-0.3693"),
    "eig(A − B K_I)": ("-0.2669", "0.6405+0.5942j", "0.6405-0.5942j"),
}
PAPER_RHO_KS = "0.4167"
#: Sigma0's controller block is "barely" changed in the plant block: below this fraction.
PLANT_CHANGE_FRACTION = 0.01
#: Log statistics must lie within this many standard deviations of the theory.
SIGMAS = 4.0


@dataclass(frozen=True)
class Row:
    """One line of the table; ``agrees`` is None where there is nothing to hold against."""

    quantity: str
    paper: str
    ours: str
    agrees: bool | None

    def to_json(self) -> dict[str, Any]:
        return {
            "quantity": self.quantity,
            "paper": self.paper,
            "ours": self.ours,
            "agrees": self.agrees,
        }


def _decimals(text: str) -> int:
    head = text.lstrip("+-").split("+")[0].split("-")[0]
    return len(head.split(".")[1]) if "." in head else 0


def _fmt(z: complex, like: str, extra: int = 0) -> str:
    """``z`` printed as the paper prints ``like`` (same decimals, ``extra`` more)."""
    d = _decimals(like) + extra
    re = f"{z.real:.{d}f}"
    if complex(like).imag == 0:
        return re
    return f"{re}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.{d}f}j"


def _pretty(values: Sequence[str]) -> str:
    """``a+bj, a-bj`` shown as ``a ± bj``; minus signs as printed."""
    out: list[str] = []
    i = 0
    while i < len(values):
        v = values[i]
        if i + 1 < len(values) and "j" in v and values[i + 1] == v.replace("+", "-", 1):
            re, im = v[:-1].rsplit("+", 1)
            out.append(f"{re} ± {im}j")
            i += 2
        else:
            out.append(v)
            i += 1
    return ", ".join(out).replace("-", "−")


def match_spectrum(printed: Sequence[str], eigenvalues: npt.ArrayLike) -> list[complex]:
    """Each printed eigenvalue's nearest computed one (each computed one used once)."""
    left = list(np.asarray(eigenvalues, dtype=complex))
    out = []
    for p in printed:
        target = complex(p)
        out.append(left.pop(int(np.argmin([abs(z - target) for z in left]))))
    return out


def agrees_to_printed_digits(printed: str, z: complex) -> bool:
    """``z`` within one unit of the printed number's last digit (in real and imaginary
    part): the paper's gains are themselves printed rounded, so the spectra computed from
    them can round the other way (K_U as printed gives 0.62755 for the paper's 0.6275)."""
    unit = 10.0 ** -_decimals(printed)
    p = complex(printed)
    return abs(z.real - p.real) <= unit * (1 + 1e-9) and abs(z.imag - p.imag) <= unit * (1 + 1e-9)


def spectra(models: Mapping[str, Model]) -> dict[str, npt.NDArray[np.complex128]]:
    """The matrices of :data:`PAPER_SPECTRA` from the bundled ``KS``, ``KU``, ``KI`` models."""
    out: dict[str, npt.NDArray[np.complex128]] = {}
    for which in ("KS", "KU", "KI"):
        m = models[which]
        p, c = m.plant, m.controller
        assert p is not None and c.C is not None, "the bundled models have a plant and K"
        k = which[1]
        out[f"eig(A − B K_{k} − L C)"] = np.linalg.eigvals(c.A).astype(complex)
        out[f"eig(A − B K_{k})"] = np.linalg.eigvals(p.A + p.B @ c.C).astype(complex)
        out["eig(A − L C)"] = np.linalg.eigvals(p.A - c.B @ p.C).astype(complex)
    return out


def spectrum_rows(models: Mapping[str, Model]) -> list[Row]:
    """The printed spectra and ``rho(A - B K_S - L C)`` beside ours."""
    ours = spectra(models)
    rho = float(np.max(np.abs(np.linalg.eigvals(models["KS"].controller.A))))
    rows = [Row("ρ(A − B K_S − L C)", PAPER_RHO_KS, f"{rho:.4f}", f"{rho:.4f}" == PAPER_RHO_KS)]
    for name, printed in PAPER_SPECTRA.items():
        got = match_spectrum(printed, ours[name])
        shown = [_fmt(z, p) for z, p in zip(got, printed, strict=True)]
        text = _pretty(shown)
        if shown != list(printed):  # rounds the other way: show the next digit too
            finer = [_fmt(z, p, extra=1) for z, p in zip(got, printed, strict=True)]
            text += f" ({_pretty(finer)})"
        ok = all(agrees_to_printed_digits(p, z) for p, z in zip(printed, got, strict=True))
        rows.append(Row(name, _pretty(printed), text, ok))
    return rows


def verdict_rows(audits: Mapping[str, Mapping[str, Any]]) -> list[Row]:
    """Section 5.2 in words beside the verdicts and the logs (``audits``: audit JSONs)."""
    ks, ku, ki = audits["KS"], audits["KU"], audits["KI"]
    kal = {w: audits[w]["estimators"][KALMAN] for w in ("KS", "KU", "KI")}
    ki_rms = kal["KI"]["final_error_rms"]
    return [
        Row(
            "K_S: attacker's error on xc",
            "→ 0 quickly: perfect estimate",
            f"{ks['verdict']} (tr Σc ≤ 1e-3 prior at k = {ks['leak_time']}; "
            f"log: final rms {num(kal['KS']['final_error_rms'], '.2g')})",
            ks["verdict"] == "leaks",
        ),
        Row(
            "K_U: attacker's error on xc",
            "stays noisy: no perfect estimate",
            f"{ku['verdict']} (residual ratio {num(ku['residual_ratio'], '.3g')}; "
            f"log: relative error {num(kal['KU']['relative_final_error'], '.3g')})",
            ku["verdict"] in ("confidential", "partial"),
        ),
        Row(
            "K_I: attacker's error on xc",
            "→ 0, not exponentially; not 0 after 10⁶ steps",
            f"{ki['verdict']} (log of {ki['samples']} samples: final rms {num(ki_rms, '.2g')})",
            ki["verdict"] == "leaks-slowly" and ki_rms is not None and ki_rms > 1e-9,
        ),
    ]


def defence_rows(
    designs: Sequence[DefenceResult], audits: Mapping[float, Mapping[str, Any]]
) -> list[Row]:
    """Section 5.3 (K_S defended at each ``gamma_p``) beside the design and its log."""
    rows: list[Row] = []
    for d in designs:
        g = d.options.gamma_p
        doc = audits[g]
        exp = log_expectations(d)
        tail = int(doc["estimators"][KALMAN]["tail_samples"])
        rms = doc["estimators"][KALMAN]["final_error_rms"]
        sd = exp.final_error_rms_sd(tail)
        px_before, px_after = d.state_trace("before", "plant"), d.state_trace("after", "plant")
        pc_before, pc_after = (
            d.state_trace("before", "controller"),
            d.state_trace("after", "controller"),
        )
        tag = f"γp = {g:g}"
        rows += [
            Row(
                f"{tag}: tr ΔΣ0",
                f"≤ {g:g}",
                f"{d.degradation:.4g}",
                d.degradation <= g * (1 + 1e-9),
            ),
            Row(
                f"{tag}: verdict",
                "no perfect estimate",
                f"{doc['verdict']} (residual ratio {num(doc['residual_ratio'], '.3g')})",
                doc["verdict"] not in ("leaks", "leaks-slowly"),
            ),
            Row(
                f"{tag}: attacker's error tr Σ̃c∞",
                "> 0",
                f"{d.attacker_error('after', True):.4g} (log: rms² {num(None if rms is None else rms**2, '.4g')}, "
                f"rms {num(rms)} vs {exp.final_error_rms:.4g} ± {sd:.2g})",
                rms is not None and abs(rms - exp.final_error_rms) <= SIGMAS * sd,
            ),
            Row(
                f"{tag}: plant E‖x‖²",
                "barely changes",
                f"{px_before:.4g} → {px_after:.4g}",
                px_after - px_before <= PLANT_CHANGE_FRACTION * px_before,
            ),
            Row(
                f"{tag}: controller E‖xc‖²",
                "gets noisier",
                f"{pc_before:.4g} → {pc_after:.4g}",
                pc_after > pc_before,
            ),
        ]
    return rows


#: Said under the table: how the spectra were compared.
FOOTNOTE = (
    "Spectra: each computed eigenvalue is paired with the nearest printed one and shown to "
    "the printed digits; they agree when within one unit of the last printed digit, since "
    "the paper prints K_U and K_I rounded to 4 decimals (K_U as printed gives 0.62755 for "
    "the printed 0.6275, shown in brackets). Defence rows: the design of "
    "confaudit.maths.defence.design, and the audit of a log recorded with the defended model, whose "
    f"Kalman error rms must lie within {SIGMAS:g} standard deviations of the theory."
)


def markdown_table(rows: Sequence[Row]) -> str:
    """The rows as a Markdown table (also readable as plain text)."""
    mark = {True: "yes", False: "**NO**", None: ""}
    lines = ["| quantity | paper | ours | agrees |", "|---|---|---|---|"]
    for r in rows:
        cells = [c.replace("|", "\\|") for c in (r.quantity, r.paper, r.ours)]
        lines.append(f"| {' | '.join(cells)} | {mark[r.agrees]} |")
    return "\n".join(lines)

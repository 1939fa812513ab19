"""The acceptance certificate: one A4 page that says PASS or FAIL and why."""

from __future__ import annotations

import hashlib
import os

from bayescal.io.outdir import atomic_path
from bayescal.qa.accept import REQUIREMENTS, down3
from bayescal.report.data import report_date
from bayescal.report.layout import PdfDoc, fixed_date
from bayescal.report.pages import DASH, method_text, verdict

__all__ = ["write_certificate"]

_SHORT = {"offset_abs_max_nT": "offset", "scale_error_max": "scale",
          "nonorthogonality_max_deg": "non-orth.", "misalignment_max_deg": "misalign.",
          "noise_nT_max": "noise", "tmi_rms_nT_max": "TMI res.",
          "tensor_rms_nT_per_m_max": "tensor"}


_COMPARED = {"offset_abs_max_nT": "|offset| per axis", "scale_error_max": "|k - 1| per axis",
             "nonorthogonality_max_deg": "|psi|, |theta|, |phi|",
             "misalignment_max_deg": "rotation angle", "noise_nT_max": "noise sd",
             "tmi_rms_nT_max": "total-field residual", "tensor_rms_nT_per_m_max": "tensor RMS"}


def _sha(path):
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()[:16]
    except OSError:
        return "unreadable"


def _num(x, unit=""):
    return DASH if x is None else f"{x:.4g} {unit}".rstrip()


def write_certificate(acc, path):
    """Write the certificate PDF of an :class:`~bayescal.accept.Acceptance`; returns the path."""
    path = os.fspath(path)
    cal = acc.loaded.calibration
    date = report_date(cal)
    cal_file = cal.path or os.path.join(acc.loaded.folder, "calibration.json")
    run = getattr(cal, "run_id", None)
    with atomic_path(path) as tmp, PdfDoc(
            tmp, title=f"acceptance certificate, {cal.array}",
            subject=f"Acceptance of magnetometer array {cal.array} against "
            f"{os.path.basename(str(acc.spec.path))}", date=fixed_date(date),
            date_text=date or "date not recorded",
            keywords=None if run is None else f"bayescal-run-id:{run}") as doc:
        p = doc.page("Acceptance certificate")
        d = acc.loaded.draws
        rows = [
            ["array", f"{cal.array} ({len(cal.names)} sensors: {', '.join(cal.names)}; "
                      f"reference {cal.reference})"],
            ["calibration date", date or "not recorded in the calibration"],
            ["calibration method", method_text(cal)],
            ["posterior", f"{verdict(cal)[0]}, {d.n} draws" if d.sampled
             else "none (point estimate only)"],
            ["calibration file", f"{cal_file}  (sha256 {_sha(cal_file)})"],
            ["spec file", f"{acc.spec.path}  (sha256 {_sha(acc.spec.path)})"],
            ["required probability", f"{acc.spec.probability:g} that a requirement holds for "
                                     "every sensor at once"],
        ]
        p.table(None, rows, [0.24, 0.76], align="ll", size=8)
        p.space(0.15)
        word = "PASS" if acc.passed else "FAIL"
        p.big(word, size=54, boxed=True)
        p.space(0.1)
        if not acc.converged:
            p.text("The calibration did not converge, so it cannot pass: run calibrate again "
                   "with more epochs or more steps.", size=10, weight="bold")
        else:
            nf = sum(not r.passed for r in acc.results)
            p.text(f"{len(acc.results) - nf} of {len(acc.results)} requirements pass.", size=10,
                   weight="bold")
        p.space(0.1)
        p.heading("Requirements", size=11)
        rows = []
        for r in acc.results:
            prob = down3(r.probability) if r.sampled else f"{r.probability:.0f} (point)"
            rows.append([r.key, _COMPARED.get(r.key, r.what), f"<= {_num(r.limit, r.unit)}",
                         f"{_num(r.measured, r.unit)}" + (f" ({r.where})" if r.where else ""),
                         _num(r.quantile, r.unit), prob, "PASS" if r.passed else "FAIL"])
        p.table(["requirement", "compared", "limit", "measured (worst)",
                 f"worst at {acc.spec.probability:g}", "P(holds)", "verdict"], rows,
                [0.23, 0.17, 0.11, 0.19, 0.11, 0.11, 0.08], align="lllrrrl", size=6.5,
                bold=[i for i, r in enumerate(acc.results) if not r.passed])
        p.text("Measured: the worst value over sensors and components of the posterior-mean "
               "calibration. Worst at p: the p-quantile over the posterior draws of that worst "
               "value; a requirement passes when P(holds) >= p, which is about when this "
               "quantile is within the limit. P(holds): the fraction of posterior draws in which "
               "the requirement holds for every sensor at once. Misalignment is the rotation "
               "angle between a sensor's frame and the reference's.", size=7.5)
        if not acc.sampled:
            p.text("No posterior draws (least squares): each requirement is tested on the point "
                   "estimate, so the probability is NOT available; '1 (point)' / '0 (point)' "
                   "only say whether the point estimate is within the limit.", size=8.5,
                   weight="bold")
        sensors = list(cal.names)
        if any(REQUIREMENTS[r.key][2] == "array" for r in acc.results):
            sensors.append("array")
        p.heading("Probability that each requirement holds, per sensor", size=10)
        keys = [r.key for r in acc.results]
        rows = []
        for s in sensors:
            rows.append([s] + [(down3(r.per_sensor[s]) if s in r.per_sensor else DASH)
                               for r in acc.results])
        w = min(0.13, 0.84 / max(1, len(keys)))
        p = doc.table(p, "Acceptance certificate", ["sensor"] + [_SHORT[k] for k in keys], rows,
                      [0.14] + [w] * len(keys), size=7)
        for n in acc.notes:
            p = doc.ensure(p, p.text_height("Note: " + n, 7.5), "Acceptance certificate")
            p.text("Note: " + n, size=7.5)
        if p.remaining > 1.0:
            p.y = max(p.y, 11.69 - 0.7 - 0.9)
            p.text("Checked by: ______________________________        Date: ________________",
                   size=9)
        doc.add(p)
    return path

"""The calibration report: an A4 PDF that says, page by page, what the calibration found.

Pages, in order (each is skipped gracefully, with a note, when what it needs
is absent):

1. summary: array, date, method, the convergence verdict in large type, the
   headline residuals (total field per sensor, uniform-field tensor, noise floor);
2. attitude coverage: the reference sensor's field directions on the sphere and
   each sensor's coverage, missing directions and poorly determined parameters;
3. per sensor, a table of offset, scale, non-orthogonality, misalignment and
   noise (mean, sd, 90 % HDI; "–" when absent, as for least squares);
4. the total-field residual against time and as a histogram, raw and calibrated;
   then the model checks (:mod:`bayescal.report.checkpages`): posterior predictive
   checks of the residual, a map of it over field direction, held-out validation;
5. convergence: R-hat and ESS per quantity and sensor, trace and rank plots;
6. a corner plot of one sensor's main parameters from the posterior draws, then what the
   data determine and the pair plot of the ridge (:mod:`bayescal.report.identify_page`);
7. the tensor elements over the recording with their calibration bands (only for
   an array that has a tensor);
8. every warning, in plain words.

The page builders live in :mod:`bayescal.reportpages`; the numbers behind them
in :mod:`bayescal.reportdata`.
"""

from __future__ import annotations

import os

import numpy as np

from bayescal.io.draws import draws_from_point, draws_from_posterior
from bayescal.io.outdir import atomic_path
from bayescal.report import pages as rp
from bayescal.report.checkpages import model_check_page
from bayescal.report.data import report_date
from bayescal.report.identify_page import identifiability_page
from bayescal.report.layout import PdfDoc, fixed_date

__all__ = ["write_report"]


def write_report(path, cal, posterior=None, recording=None, array=None):
    """Write the calibration report PDF.

    Parameters
    ----------
    path : str or os.PathLike
        The PDF to write, or a folder (``report.pdf`` is written in it).
    cal : Calibration
    posterior : xarray.DataTree, optional
        The ArviZ posterior (``posterior.nc``) of a ``bayes`` calibration.
    recording : Recording, optional
        The calibration recording; without it the coverage map, the residual
        series and the tensor bands are replaced by a note.
    array : ArrayConfig, optional
        The array description (for its sensor type and site field).

    Returns
    -------
    str
        The path written.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "report.pdf")
    notes = []
    if posterior is not None:
        draws = draws_from_posterior(posterior, cal.names)
    else:
        draws = draws_from_point(cal)
        if cal.method == "bayes":
            notes.append("No posterior draws were given to the report: uncertainties come from "
                         "calibration.json only, and the trace, pair and band plots are left out.")
    if recording is None:
        notes.append("No recording was given to the report: the coverage map, the residual "
                     "series and the tensor over the recording are left out.")
    date = report_date(cal, recording)
    run = getattr(cal, "run_id", None)
    with np.errstate(invalid="ignore", divide="ignore"), atomic_path(path) as tmp, PdfDoc(
            tmp, title=f"calibration report, {cal.array}",
            subject=f"Calibration of magnetometer array {cal.array} ({cal.method})",
            date=fixed_date(date), date_text=date or "date not recorded",
            keywords=None if run is None else f"bayescal-run-id:{run}") as doc:
        table = None
        if posterior is not None and cal.method == "bayes":
            from bayescal.report.data import convergence_table

            table = convergence_table(posterior, cal.names)
        rp.summary_page(doc, cal, draws, date, recording, array, notes, table=table)
        rp.coverage_page(doc, cal, recording)
        rp.parameter_pages(doc, cal)
        rp.residual_pages(doc, cal, recording)
        model_check_page(doc, cal)
        rp.convergence_pages(doc, cal, posterior, draws, table=table)
        rp.pair_page(doc, cal, draws)
        identifiability_page(doc, cal, draws)
        rp.tensor_page(doc, cal, draws, recording)
        rp.warnings_page(doc, cal, notes)
    return path

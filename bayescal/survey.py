"""Streaming application of a calibration to a survey of any length.

:func:`apply_survey` reads the survey in blocks (:mod:`bayescal.io.stream`),
and per block computes the point-calibrated fields, their bands, |B| and its
band and, when the geometry allows, the gradient tensor with its band
(:mod:`bayescal.calib.bands`: the draws' moments are computed once, so a block
costs the same for 100 or 10,000 draws), formats the rows and writes them in
order. Memory is bounded by a few blocks whatever the survey's length.

With a Dask ``client``, blocks are parsed, computed and formatted on its
workers (the band model is scattered once) while this process reads and
writes; the output is the same as without one.

Output columns (CSV or Parquet): ``t``; every sensor's calibrated reading
under the contract's names (``s1_x``...); ``F_ref`` and the input's other
columns unchanged; the raw readings as ``s1_x_raw``...; the band of each
calibrated component ``s1_x_lo``, ``s1_x_hi``...; the magnitude ``s1_F`` with
``s1_F_lo``, ``s1_F_hi``; the tensor ``G_xx`` ... with ``_lo``, ``_hi``,
``_cal_sd`` (calibration part) and ``_noise_sd`` (noise part). Calibrated
values and bands are rounded to the data's precision (the decimals of the
sensor columns; the tensor to that over the largest operator weight).

A calibration whose chosen model has correction terms (nonlinearity,
temperature, eddy currents; :mod:`bayescal.bayes.surveyterms`) has them
subtracted from the raw readings of each block before the offset and matrix,
their coefficients' uncertainty in the calibration part of the bands. The
eddy-current term's ``dx/dt`` needs each block's neighbour epochs: each block
then travels with the last few rows of the block before it and the first few
of the one after (:func:`with_neighbours`), so the output does not depend on
the block size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bayescal.calib.bands import band_model, check_band
from bayescal.calib.tensor import TENSOR_COLUMNS, tensor_operator_or_none
from bayescal.errors import InputError
from bayescal.io.stream import (
    ChunkWriter,
    check_min_rows,
    exact_at,
    exact_decimals,
    format_block,
    parse_block,
    precision_decimals,
)

__all__ = ["ApplyPlan", "ApplySummary", "apply_survey", "output_columns", "process_block"]

_AXES = ("x", "y", "z")


@dataclass
class ApplyPlan:
    """Everything a worker needs to turn a :class:`~bayescal.io.stream.Block` into rows."""

    model: object
    header: list
    sensors: list
    path: str
    skip_bad: bool
    saturation: float | None
    columns: list
    extra: list
    has_f_ref: bool
    field_decimals: int
    tensor_decimals: int
    field_bands: bool = True
    kind: str = "csv"
    check: object = None          # Draws for the per-block band check, or None
    check_epochs: int = 3
    n_draws: int | None = None
    seed: int = 0
    kept_decimals: dict = field(default_factory=dict)   # of the columns kept as read
    check_every: int = 1          # the band check on blocks 0-3 and every this many after
    terms: object = None          # SurveyTerms (bayescal.bayes.surveyterms) or None

    def checks(self, index):
        """True when block ``index`` gets the band check."""
        return self.check is not None and (index < 4 or index % self.check_every == 0)


@dataclass
class BlockResult:
    """One block's output: the rows (text or columns), counts and the band check."""

    index: int
    payload: object
    n: int
    skipped: list
    worst: float
    nbytes: int = 0
    checked: int = 0


@dataclass
class ApplySummary:
    """What :func:`apply_survey` did.

    Attributes
    ----------
    epochs : int
        Rows written.
    skipped : list of (int, str)
    blocks : int
    band_check_worst : float
        Largest difference between a Gaussian band edge and the draw-by-draw
        one at the checked epochs, in Monte Carlo standard errors.
    band_check_epochs : int
    columns : list of str
    tensor : bool
    """

    epochs: int = 0
    skipped: list = field(default_factory=list)
    blocks: int = 0
    band_check_worst: float = 0.0
    band_check_epochs: int = 0
    columns: list = field(default_factory=list)
    tensor: bool = False


def output_columns(sensors, extra, has_f_ref, tensor, field_bands=True, cal_sd=True):
    """The output's column names, in order."""
    cols = ["t"] + [f"{s}_{a}" for s in sensors for a in _AXES]
    if has_f_ref:
        cols.append("F_ref")
    cols += list(extra)
    cols += [f"{s}_{a}_raw" for s in sensors for a in _AXES]
    if field_bands:
        cols += [f"{s}_{a}_{e}" for s in sensors for a in _AXES for e in ("lo", "hi")]
    cols += [f"{s}_F{e}" for s in sensors for e in ("", "_lo", "_hi")]
    if tensor:
        for c in TENSOR_COLUMNS:
            cols += [c, f"{c}_lo", f"{c}_hi"] + ([f"{c}_cal_sd"] if cal_sd else []) \
                + [f"{c}_noise_sd"]
    return cols


def process_block(block, plan, context=None):
    """Parse, calibrate, band and format one block (runs on a worker or here).

    ``context``: the block's neighbour rows (:func:`with_neighbours`), or None.

    Returns
    -------
    BlockResult
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):          # small matrix products: BLAS threads only contend
        return _process_block(block, plan, context)


#: Rows of each neighbour block that travel with a block (the nearest good one is used).
NEIGHBOUR_ROWS = 8


def with_neighbours(blocks, rows=NEIGHBOUR_ROWS):
    """Yield ``(block, (before, after))``: each block with a few rows of its neighbours.

    ``before`` is a :class:`~bayescal.io.stream.Block` of the last ``rows`` rows
    of the block before, ``after`` of the first ``rows`` of the block after
    (None at the survey's ends). One block is held back until the next is read.
    """
    prev, cur = None, None
    for b in blocks:
        if cur is not None:
            yield cur, (prev, _edge(b, rows, head=True))
            prev = _edge(cur, rows, head=False)
        cur = b
    if cur is not None:
        yield cur, (prev, None)


def _edge(block, rows, head):
    """The first (``head``) or last ``rows`` rows of a block, as a small block."""
    from bayescal.io.stream import Block

    if block.columns is not None:
        sl = slice(0, rows) if head else slice(-rows, None)
        return Block(index=-1, first_line=0, columns={c: v[sl] for c, v in block.columns.items()})
    raw = block.raw if block.raw is not None else (block.text or "").encode()
    if head:
        cut = 0
        for _ in range(rows):
            j = raw.find(b"\n", cut)
            if j < 0:
                cut = len(raw)
                break
            cut = j + 1
        return Block(index=-1, first_line=0, raw=raw[:cut])
    start = len(raw.rstrip(b"\n"))
    for _ in range(rows):
        start = raw.rfind(b"\n", 0, start)
        if start < 0:
            break
    return Block(index=-1, first_line=0, raw=raw[start + 1:])


def _neighbour(edge, plan, t, before):
    """``(t, readings (S, 3))`` of the good row of ``edge`` nearest the block, or None."""
    if edge is None:
        return None
    try:
        ch = parse_block(edge, plan.header, plan.sensors, plan.path, True, plan.saturation)
    except InputError:        # not text: the block itself says so when it is read
        return None
    if not ch.n:
        return None
    te = ch.data["t"]
    ok = np.flatnonzero(te < t[0]) if before else np.flatnonzero(te > t[-1])
    if not len(ok):
        return None
    j = int(ok[-1] if before else ok[0])
    return float(te[j]), ch.readings(plan.sensors)[j]


def _process_block(block, plan, context=None):
    """:func:`process_block` without touching the BLAS threads (the caller limits them)."""
    ch = parse_block(block, plan.header, plan.sensors, plan.path, plan.skip_bad,
                     plan.saturation)
    n = ch.n
    if n == 0:
        return BlockResult(block.index, b"" if plan.kind == "csv" else None, 0, ch.skipped, 0.0,
                           block.nbytes)
    x = ch.readings(plan.sensors)
    m = plan.model
    var = None
    if plan.terms is not None and plan.terms.sensors:   # the chosen terms, before O and M
        t = ch.data["t"]
        nb = ((_neighbour(context[0], plan, t, True), _neighbour(context[1], plan, t, False))
              if context is not None else (None, None))
        delta, var = plan.terms.correction(x, t, ch.data, *nb)
        x = x - delta
    ev = m.evaluate(x, tensor=m.W is not None, extra_var=var)
    worst, checked = 0.0, 0
    if plan.checks(block.index) and m.draws:
        k = np.unique(np.linspace(0, n - 1, min(plan.check_epochs, n)).astype(int))
        worst = check_band(m, plan.check, x[k], plan.n_draws, plan.seed, n_noise=1,
                           max_draws=1000).worst
        checked = len(k)
    def exact(c):
        """The decimals of a column kept as read: the first block's, or more when needed."""
        d0 = plan.kept_decimals.get(c, 0)
        if exact_at(ch.data[c], d0):       # the usual case, one test: max(d, d0) == d0
            return d0
        d = exact_decimals(ch.data[c])
        return None if d is None or d0 is None else max(d, d0)

    cols, dec = [ch.data["t"]], [exact("t")]
    fd, gd = plan.field_decimals, plan.tensor_decimals
    for i in range(len(plan.sensors)):
        for a in range(3):
            cols.append(ev["fields"][:, i, a])
            dec.append(fd)
    passthrough = (["F_ref"] if plan.has_f_ref else []) + list(plan.extra)
    passthrough += [f"{s}_{a}" for s in plan.sensors for a in _AXES]
    for c in passthrough:
        cols.append(ch.data[c])
        dec.append(exact(c))
    if plan.field_bands:
        for i in range(len(plan.sensors)):
            for a in range(3):
                cols += [ev["field_lo"][:, i, a], ev["field_hi"][:, i, a]]
                dec += [fd, fd]
    for i in range(len(plan.sensors)):
        cols += [ev["F"][:, i], ev["F_lo"][:, i], ev["F_hi"][:, i]]
        dec += [fd, fd, fd]
    if m.W is not None:
        sdd = min(gd + 1, 6)
        for j in range(6):
            cols += [ev["G"][:, j], ev["G_lo"][:, j], ev["G_hi"][:, j]]
            dec += [gd, gd, gd]
            if ev["G_cal_sd"] is not None:
                cols.append(ev["G_cal_sd"][:, j])
                dec.append(sdd)
            cols.append(np.full(n, m.noise_sd_G[j]))
            dec.append(sdd)
    if plan.kind == "csv":
        payload = format_block(cols, dec, as_buffer=True)
    else:
        payload = [c if d is None else np.round(c, d) for c, d in zip(cols, dec, strict=True)]
    return BlockResult(block.index, payload, n, ch.skipped, worst, block.nbytes, checked)


def _tensor_decimals(field_decimals, W):
    if W is None:
        return field_decimals
    quantum = 10.0 ** -field_decimals * float(np.abs(W).max())
    return int(min(max(math.ceil(-math.log10(quantum)), 0), 6))


def make_plan(cal, draws, reader, level=90.0, n_draws=None, seed=0, field_bands=True,
              out_kind="csv", skip_bad=False, check_epochs=3, check_spacing=50_000):
    """The :class:`ApplyPlan` of a calibration and an opened survey.

    The data's precision is read from the sensor columns of the first block.
    The Gaussian bands are checked against draw-by-draw ones at ``check_epochs``
    epochs of each of the first 4 blocks and then of a block every about
    ``check_spacing`` epochs (so the check costs a few per cent of the run).

    Returns
    -------
    plan : ApplyPlan
    first : Block or None
        The first block (already read; pass it to :func:`apply_survey`).
    blocks : iterator
        The rest of the blocks.
    """
    from bayescal.bayes.surveyterms import survey_terms

    op, _ = tensor_operator_or_none(cal.positions)
    model = band_model(cal, draws, n_draws=n_draws, seed=seed, level=level, operator=op)
    terms = survey_terms(cal.diagnostics or {}, list(cal.names), reader.header)
    blocks = reader.blocks()
    first = next(blocks, None)
    fd, kept = 1, {}
    if first is not None:
        ch = parse_block(first, reader.header, reader.sensors, reader.path, True,
                         reader.saturation)
        if ch.n:
            fd = max(precision_decimals(ch.data[f"{s}_{a}"]) for s in reader.sensors
                     for a in _AXES)
            kept = {c: exact_decimals(v) for c, v in ch.data.items()}
    has_f = "F_ref" in reader.header
    cols = output_columns(reader.sensors, reader.extra, has_f, op is not None, field_bands,
                          cal_sd=bool(model.draws))
    clash = [c for c in reader.extra if cols.count(c) > 1]
    if clash:
        raise InputError(f"the recording already has a column {clash[0]!r} that apply writes "
                         "(is it already calibrated?)", reader.path)
    plan = ApplyPlan(model=model, header=reader.header, sensors=reader.sensors,
                     path=reader.path, skip_bad=skip_bad, saturation=reader.saturation,
                     columns=cols, extra=reader.extra, has_f_ref=has_f, field_decimals=fd,
                     tensor_decimals=_tensor_decimals(fd, model.W), field_bands=field_bands,
                     kind=out_kind, check=draws if model.draws else None,
                     check_epochs=check_epochs, n_draws=n_draws, seed=seed,
                     kept_decimals=kept,
                     check_every=max(1, round(check_spacing / reader.block_rows)),
                     terms=terms)
    return plan, first, blocks


def apply_survey(plan, first, blocks, out_path, metadata, client=None, progress=None,
                 in_flight=None, threads=1):
    """Write the calibrated survey block by block.

    Parameters
    ----------
    plan, first, blocks : from :func:`make_plan`.
    out_path : str
        ``*.parquet`` or CSV; written to ``out_path.tmp`` and renamed when complete.
    metadata : dict of str to str
    client : dask.distributed.Client or None
        Blocks are processed on its workers when given.
    progress : Progress or None
        Stepped once per block with its size in MB.
    in_flight : int or None
        Blocks submitted ahead (default twice the workers, at least 2).
    threads : int
        Without a client: blocks processed by this many threads at once
        (numpy and pandas release the GIL for most of the work).

    Returns
    -------
    ApplySummary
    """
    summary = ApplySummary(columns=list(plan.columns), tensor=plan.model.W is not None)

    def take(res):
        summary.epochs += res.n
        summary.blocks += 1
        summary.skipped += res.skipped
        if res.worst > summary.band_check_worst:
            summary.band_check_worst = res.worst
        summary.band_check_epochs += res.checked
        if res.n:
            w.write(res.payload, rows=res.n)
        if progress is not None:
            progress.step(res.nbytes / 1e6,
                          note=f"block {res.index + 1}, {summary.epochs:,} epochs")

    def all_blocks():
        gen = [first] if first is not None else []
        gen = _chain(gen, blocks)
        if plan.terms is not None and plan.terms.eddy:   # dx/dt at a block's ends
            yield from with_neighbours(gen)
        else:
            yield from ((b, None) for b in gen)

    with ChunkWriter(out_path, metadata, plan.columns) as w:
        if client is None and threads <= 1:
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                for b, ctx in all_blocks():
                    take(_process_block(b, plan, ctx))
        elif client is None:
            _run_on_threads(threads, plan, all_blocks(), take)
        else:
            _run_on_client(client, plan, all_blocks(), take, in_flight)
        check_min_rows(summary.epochs, plan.path, len(summary.skipped))
    summary.skipped.sort()
    return summary


def _chain(*its):
    for it in its:
        yield from it


def _run_on_threads(threads, plan, blocks, take):
    """Process blocks on a thread pool, a few in flight, results taken in order."""
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    with threadpool_limits(1), ThreadPoolExecutor(threads) as pool:
        pending = []
        for b, ctx in blocks:
            pending.append(pool.submit(_process_block, b, plan, ctx))
            while len(pending) > threads:
                take(pending.pop(0).result())
        while pending:
            take(pending.pop(0).result())


def _run_on_client(client, plan, blocks, take, in_flight=None):
    """Submit blocks to a Dask client, keep a few in flight, take results in order."""
    if in_flight is None:
        try:
            nw = len(client.scheduler_info().get("workers", {})) or 1
        except Exception:  # a client that cannot tell
            nw = 1
        in_flight = max(2, 2 * nw)
    [plan_f] = client.scatter([plan], broadcast=True)
    pending = []
    for b, ctx in blocks:
        pending.append(client.submit(process_block, b, plan_f, ctx, pure=False))
        while len(pending) >= in_flight:
            take(pending.pop(0).result())
    while pending:
        take(pending.pop(0).result())

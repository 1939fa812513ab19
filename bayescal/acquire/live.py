"""Guidance during a session: :func:`bayescal.acquire.guidance.guide` in a worker thread.

The session hands every good row to :meth:`GuidanceWorker.add` and reads
:attr:`GuidanceWorker.latest` when it redraws. About once a second
the worker takes the rows so far, updates the fast posterior (warm-started from
the last one) and the advice, so the reading loop never waits for the numerics
(a serial port without flow control would lose bytes if it did). With a
``guide_file`` the advice is also written there as JSON (written to a temporary
file and renamed, so a reader never sees half of it): the side channel that the
fake device's ``--follow`` mode reads.

At high rates the worker keeps an even decimation of the rows, at most about
:data:`KEEP_HZ` a second, each standing for the rows it skipped (the
information is a sum of similar terms, so the posterior sd is that of all the
rows); that keeps the reading loop's work per row at a counter increment.
"""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np

from bayescal.acquire.guidance import guide
from bayescal.errors import BayescalError

__all__ = ["GuidanceWorker", "guidance_record", "guidance_summary", "screen_lines"]

KEEP_HZ = 400.0
HOLD_S = 2.0  # the advice's k: epochs the operator would collect in this long at the next attitude


def guidance_record(g, elapsed=None):
    """A JSON-able dict of one :class:`~bayescal.acquire.guidance.Guidance`."""
    rec = {"samples": int(g.posterior.n), "direction": [round(float(v), 6) for v in g.best],
           "current": [round(float(v), 6) for v in g.current], "instruction": g.instruction,
           "target": g.target.name, "sd": g.sd_now, "sd_best": g.sd_best, "unit": g.target.unit,
           "k": g.k, "fit_ratio": None if not np.isfinite(g.fit_ratio) else g.fit_ratio,
           "fitted": bool(g.posterior.fitted),
           "spec_passes": None if g.spec is None else bool(g.spec.passes)}
    if elapsed is not None:
        rec["t"] = round(float(elapsed), 3)
    return rec


def screen_lines(line, worker):
    """The live screen: the session's status ``line``, then the guidance's lines."""
    g = worker.latest if worker is not None else None
    err = [f"note     {worker.error}"] if worker is not None and worker.error else []
    if g is None:
        return [line] + (["next     turn the array slowly through many attitudes"]
                         if worker is not None else []) + err
    return [line, *g.lines(), *err]


def guidance_summary(g):
    """What the final summary adds about the guidance (empty without one)."""
    if g is None or not g.posterior.fitted:
        return ""
    out = f", {g.target.name} sd {g.target.sd:.3g} {g.target.unit}"
    if g.spec is not None:
        out += ", spec predicted to pass" if g.spec.passes else ", spec not yet predicted to pass"
    return out


class GuidanceWorker:
    """Updates the guidance from the rows so far, about every ``every`` seconds, in a thread.

    Parameters
    ----------
    array : ArrayConfig
        Sensors, reference, field and priors.
    spec : Spec, optional
        Target the acceptance spec (``--spec``).
    every : float
    guide_file : str, optional
        Where to write each update as JSON.
    on_update : callable, optional
        Called with each :class:`~bayescal.acquire.guidance.Guidance` (in the worker thread).
    k : int, optional
        Epochs per candidate attitude; by default what arrives in :data:`HOLD_S` s.
    """

    def __init__(self, array, spec=None, every=1.0, guide_file=None, on_update=None, k=None):
        from bayescal.bayes.priors import priors_for

        self.array = array
        self.priors = priors_for(array.sensor_type, array.priors, array.path)
        try:
            self.F = float(array.field.total())
        except (BayescalError, ImportError, ValueError, TypeError):
            self.F = 50000.0
        self.inclination = float(getattr(array.field, "inclination_deg", 60.0) or 60.0)
        self.S = len(array.sensors)
        self.spec = spec
        self.every = float(every)
        self.guide_file = os.fspath(guide_file) if guide_file else None
        self.on_update = on_update
        self.k = k
        self.latest = None
        self.error = None
        self.updates = 0
        self._rows = []
        self._data = np.empty((1024, self.S, 3))
        self._n = 0
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self._thread = None
        self._t0 = time.monotonic()
        self._marks = []
        self.n_rows = 0  # rows seen
        self._keep_every = 1  # rows per row kept (set from the rate)

    def add(self, values):
        """One good row's sensor values (3 S numbers, nT)."""
        self.n_rows += 1
        if self.n_rows % self._keep_every == 0:
            with self._lock:
                self._rows.append(values)

    def snapshot(self):
        """Every row so far, shape (N, S, 3)."""
        with self._lock:
            rows, self._rows = self._rows, []
        if rows:
            block = np.asarray(rows, float)[:, : 3 * self.S].reshape(len(rows), self.S, 3)
            need = self._n + len(block)
            if need > len(self._data):  # grow by doubling: no copy of everything every second
                grown = np.empty((max(need, 2 * len(self._data)), self.S, 3))
                grown[: self._n] = self._data[: self._n]
                self._data = grown
            self._data[self._n: need] = block
            self._n = need
        return self._data[: self._n]

    def update(self):
        """One update now (also what the thread does); returns the Guidance or None."""
        x = self.snapshot()
        n_rows = self.n_rows
        now = time.monotonic()
        self._marks = [m for m in self._marks if now - m[0] <= 3.0] + [(now, n_rows)]
        (t0, n0), (t1, n1) = self._marks[0], self._marks[-1]
        rate = (n1 - n0) / (t1 - t0) if t1 > t0 else 0.0
        self._keep_every = max(self._keep_every, int(rate // KEEP_HZ) or 1)
        k = self.k or max(20, int(HOLD_S * rate))
        if not len(x):
            return None
        try:
            g = guide(x, self.F, self.priors, self.array.names, self.array.ref_index,
                      previous=self.latest, k=k, inclination_deg=self.inclination,
                      spec=self.spec, seed=self.updates, n_total=max(n_rows, len(x)))
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            self.error = f"guidance update failed: {exc}"
            return None
        self.latest = g
        self.updates += 1
        if self.on_update is not None:
            self.on_update(g)
        if self.guide_file:
            self._write(guidance_record(g, now - self._t0))
        return g

    def spec_passes(self):
        """Whether the latest update predicts that the spec passes."""
        g = self.latest
        return bool(g is not None and g.spec is not None and g.spec.passes)

    def spec_message(self):
        """Why ``--until-spec`` stopped."""
        g = self.latest
        return (f"--until-spec: the spec is predicted to pass (P >= {self.spec.probability:g}) "
                f"after {g.posterior.n} samples")

    def _write(self, rec):
        tmp = self.guide_file + ".tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(rec, fh)
            os.replace(tmp, self.guide_file)
        except OSError as exc:
            self.error = f"cannot write {self.guide_file}: {exc.strerror or exc}"

    def _loop(self):
        while not self._halt.wait(self.every):
            try:
                self.update()
            except Exception as exc:  # advice must never end a recording
                self.error = f"guidance stopped: {type(exc).__name__}: {exc}"
                return

    def start(self):
        """Start the worker thread."""
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="bayescal-guidance")
        self._thread.start()
        return self

    def stop(self):
        """Stop the worker thread (waits for an update in progress)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

"""History of a build or a sensor serial from the archive: drift between calibrations.

For each sensor, quantity (offset, scale, noise; non-orthogonality and
misalignment too) and component, consecutive calibrations are compared from
their stored posterior means and sds, taken as Gaussian and independent: the
change ``d = m2 - m1`` has sd ``s = sqrt(s1^2 + s2^2)``, and the probability that
the quantity changed is ``P = 2 Phi(|d| / s) - 1``: the posterior probability
mass of the change on the side of zero where it lies, less the mass on the
other side (0 for no evidence, near 1 for a clear change). A change is called
a drift when ``P >= DRIFT_P`` (0.999, |d| > 3.3 s: with dozens of comparisons
per sensor history, a lower threshold would call chance a drift).
Without sds (least squares) no probability is given.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field

__all__ = ["DRIFT_P", "Change", "History", "format_history", "history", "plot_history"]

DRIFT_P = 0.999
_LABEL = {"offset_nT": ("offset", "nT"), "scale": ("scale", ""),
          "noise_nT": ("noise", "nT"), "nonorthogonality_deg": ("non-orthogonality", "deg"),
          "misalignment_deg": ("misalignment", "deg")}
_AXIS = "xyz"


@dataclass
class Change:
    """One quantity between two consecutive calibrations."""

    serial: str | None
    sensor: str
    quantity: str
    component: int
    before: tuple       # (calibration id, build, when, mean, sd)
    after: tuple
    delta: float
    sd: float | None
    probability: float | None

    @property
    def drift(self):
        """True when the change is a drift (``probability >= DRIFT_P``)."""
        return self.probability is not None and self.probability >= DRIFT_P

    @property
    def label(self):
        """``offset x``, ``noise`` ..."""
        name = _LABEL.get(self.quantity, (self.quantity, ""))[0]
        return name if self.quantity == "noise_nT" else f"{name} {_AXIS[self.component]}"


@dataclass
class History:
    """The history of a build or a serial: the series and the changes between calibrations."""

    what: str
    series: dict = field(default_factory=dict)   # (serial, sensor, quantity, comp) -> [rows]
    changes: list = field(default_factory=list)

    @property
    def drifts(self):
        """The changes called drifts."""
        return [c for c in self.changes if c.drift]


def _phi(x):
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def history(archive, build=None, serial=None, quantities=None):
    """The history of a build (its sensors by name) or of one sensor serial.

    Parameters
    ----------
    archive : Archive
    build, serial : str
        One of the two.
    quantities : sequence of str, optional
        Default: every archived quantity.

    Returns
    -------
    History
    """
    from bayescal.errors import InputError

    if (build is None) == (serial is None):
        raise InputError("give one of --build NAME or --serial SERIAL")
    rows = archive.rows(build=build, serial=serial)
    what = f"build {build}" if build is not None else f"sensor serial {serial}"
    if not rows:
        raise InputError(f"the archive has no calibration of {what}", archive.where)
    out = History(what=what)
    for r in rows:
        if quantities is not None and r["quantity"] not in quantities:
            continue
        # a serial is followed across builds; a build's sensors by name
        key = (r["serial"] if serial is not None else None, r["sensor"] if serial is None
               else "", r["quantity"], r["component"])
        out.series.setdefault(key, []).append(r)
    for key, rs in out.series.items():
        for a, b in itertools.pairwise(rs):
            d = b["mean"] - a["mean"]
            sd = p = None
            if a["sd"] is not None and b["sd"] is not None:
                sd = math.hypot(a["sd"], b["sd"])
                if sd > 0:
                    p = 2.0 * _phi(abs(d) / sd) - 1.0
                else:                  # fixed by definition (the reference's misalignment)
                    p = 0.0 if d == 0 else 1.0
            out.changes.append(Change(
                serial=a["serial"], sensor=a["sensor"] if serial is None else
                f"{a['sensor']}->{b['sensor']}" if a["sensor"] != b["sensor"] else a["sensor"],
                quantity=key[2], component=key[3],
                before=(a["id"], a["build"], a["calibrated_at"], a["mean"], a["sd"]),
                after=(b["id"], b["build"], b["calibrated_at"], b["mean"], b["sd"]),
                delta=d, sd=sd, probability=p))
    return out


def _num(v, unit):
    if v is None:
        return "-"
    if unit == "":
        return f"{v:.6f}"
    return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.1f}"


def format_history(h, show=("offset_nT", "scale", "noise_nT"), all_changes=False):
    """The history as text: one line per calibration, then the changes (drifts marked)."""
    lines = [f"history of {h.what}"]
    keys = [k for k in h.series if k[2] in show]
    cal_ids = []
    for k in keys:
        for r in h.series[k]:
            if (r["id"], r["build"], r["calibrated_at"]) not in cal_ids:
                cal_ids.append((r["id"], r["build"], r["calibrated_at"]))
    lines.append(f"{len(cal_ids)} calibrations:")
    for cid, b, when in cal_ids:
        lines.append(f"  #{cid}  {when}  build {b}")
    lines.append("changes between consecutive calibrations (mean after - before, its sd, "
                 f"P(changed)); DRIFT when P >= {DRIFT_P}:")
    for c in h.changes:
        if c.quantity not in show or not (all_changes or c.drift or True):
            continue
        unit = _LABEL.get(c.quantity, ("", ""))[1]
        who = c.serial or c.sensor
        p = "-" if c.probability is None else f"{c.probability:.4f}"
        mark = "  DRIFT" if c.drift else ""
        lines.append(f"  {who:<10} {c.label:<20} #{c.before[0]}->#{c.after[0]}  "
                     f"{_num(c.before[3], unit)} -> {_num(c.after[3], unit)} {unit}  "
                     f"change {_num(c.delta, unit)} +- {_num(c.sd, unit)}  P={p}{mark}")
    n = len(h.drifts)
    lines.append(f"{n} drift{'s' if n != 1 else ''} found" + (": " + ", ".join(
        f"{c.serial or c.sensor} {c.label} (P={c.probability:.4f})" for c in h.drifts)
        if n else ""))
    return "\n".join(lines)


def plot_history(h, path, show=("offset_nT", "scale", "noise_nT")):
    """A PDF (or PNG, by the extension) of the quantities over calibrations, 90 % bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [q for q in show if any(k[2] == q for k in h.series)]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 2.4 * len(panels) + 0.6),
                             squeeze=False)
    drift_keys = {(c.serial, c.sensor, c.quantity, c.component) for c in h.drifts}
    for ax, q in zip(axes[:, 0], panels, strict=True):
        label, unit = _LABEL[q]
        for key, rs in sorted(h.series.items(), key=lambda kv: str(kv[0])):
            if key[2] != q:
                continue
            x = list(range(len(rs)))
            m = [r["mean"] for r in rs]
            e = [1.6449 * (r["sd"] or 0.0) for r in rs]
            who = key[0] or key[1] or rs[0]["sensor"]
            name = f"{who} {_AXIS[key[3]]}" if q != "noise_nT" else who
            drift = any(d[2] == q and d[3] == key[3] and (d[0] == key[0] or d[1] ==
                                                          rs[0]["sensor"]) for d in drift_keys)
            if q == "offset_nT":       # offsets differ by hundreds of nT: show the change
                m = [v - m[0] for v in m]
            ax.errorbar(x, m, yerr=e, marker="o", ms=3, capsize=2,
                        lw=2.0 if drift else 0.8, label=name + (" (drift)" if drift else ""))
        ax.set_ylabel(f"{label}{' change' if q == 'offset_nT' else ''}"
                      f"{f' ({unit})' if unit else ''}", fontsize=8)
        ax.legend(fontsize=5, ncol=4, loc="best")
        ax.tick_params(labelsize=7)
    first = next(iter(h.series.values()), [])
    ticks = [f"#{r['id']}\n{str(r['calibrated_at'])[:16].replace('T', ' ')}" for r in first]
    for ax in axes[:, 0]:
        ax.set_xticks(range(len(ticks)))
        ax.set_xticklabels(ticks, fontsize=6)
    axes[-1, 0].set_xlabel("calibration (archive id and time, oldest first)", fontsize=8)
    fig.suptitle(f"history of {h.what} (bars: 90 % intervals)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.fspath(path))
    plt.close(fig)
    return path

"""Plot primitives of the reports: each draws on axes it is given, nothing else.

Ink is chosen to survive grey-scale printing: black lines, grey bands, and
sensors told apart by line style and marker as well as by colour.
"""

from __future__ import annotations

import numpy as np
from matplotlib.ticker import MaxNLocator

from bayescal.calib.coverage import DIRECTION_LABELS, DIRECTIONS, N_BANDS, N_SECTORS, cell_index

__all__ = [
    "BAND",
    "INK",
    "band_width",
    "cell_map",
    "intervals",
    "pair_plot",
    "residual_dots",
    "residual_series",
    "sensor_style",
    "sphere_coverage",
    "tensor_series",
    "trace_and_rank",
]

INK = "#000000"
MID = "#666666"
BAND = "#b0b0b0"
_COLOURS = ["#000000", "#0072B2", "#D55E00", "#009E73", "#555555", "#CC79A7", "#56B4E9",
            "#E69F00"]
_LINES = ["-", "--", "-.", ":"]
_MARKERS = ["o", "s", "^", "D", "v", "x", "+", "*"]


def sensor_style(i):
    """Colour, line style and marker of the i-th sensor (distinct in grey scale too)."""
    return {"color": _COLOURS[i % len(_COLOURS)], "linestyle": _LINES[i % len(_LINES)],
            "marker": _MARKERS[i % len(_MARKERS)]}


def _thin(n, most):
    return np.arange(n) if n <= most else np.linspace(0, n - 1, most).astype(int)


def sphere_coverage(ax, u, missing=()):
    """Field directions on a Mollweide map of the sphere, with the coverage cells.

    Parameters
    ----------
    ax : Axes with ``projection="mollweide"``
    u : ndarray (N, 3)
        Unit field directions.
    missing : list of str
        Labels of principal directions not seen (drawn as open markers).
    """
    counts = np.bincount(cell_index(u), minlength=N_BANDS * N_SECTORS).reshape(N_BANDS, N_SECTORS)
    sub = 8  # each cell drawn as sub x sub small quads, so its edges follow the projection
    lon = np.linspace(-np.pi, np.pi, N_SECTORS * sub + 1)
    lat = np.arcsin(np.linspace(-1.0, 1.0, N_BANDS * sub + 1))
    seen = np.repeat(np.repeat(counts > 0, sub, axis=0), sub, axis=1).astype(float)
    ax.pcolormesh(lon, lat, seen, cmap="Greys", vmin=0.0, vmax=6.0, linewidth=0,
                  shading="flat", rasterized=True)
    dense = np.linspace(-np.pi / 2, np.pi / 2, 100)
    for lo in np.linspace(-np.pi, np.pi, N_SECTORS + 1):
        ax.plot(np.full_like(dense, lo), dense, color="#8c8c8c", lw=0.4)
    dense = np.linspace(-np.pi, np.pi, 200)
    for la in np.arcsin(np.linspace(-1.0, 1.0, N_BANDS + 1))[1:-1]:
        ax.plot(dense, np.full_like(dense, la), color="#8c8c8c", lw=0.4)
    k = _thin(len(u), 4000)
    ax.scatter(np.arctan2(u[k, 1], u[k, 0]), np.arcsin(np.clip(u[k, 2], -1, 1)), s=1.0,
               color=INK, linewidths=0, rasterized=True)
    for lab, v in zip(DIRECTION_LABELS, DIRECTIONS, strict=True):
        lo, la = np.arctan2(v[1], v[0]), np.arcsin(v[2])
        seen = lab not in missing
        ax.plot(lo, la, marker="o", ms=7, mfc=("white" if not seen else MID), mec=INK, mew=1.0,
                ls="none")
        dy = -11 if la > 1.4 else 6  # keep the +z label inside the map
        ax.annotate(lab, (lo, la), xytext=(0, dy), textcoords="offset points", ha="center",
                    fontsize=6.5, bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.3,
                                        "alpha": 0.8})
    ax.set_xticklabels([])
    ax.set_yticklabels([])
    ax.grid(False)


def residual_series(ax_t, ax_h, t, r, style, label, bins=40):
    """A residual against time, with its histogram on a shared vertical axis."""
    r = np.where(np.isfinite(r), r, np.nan)  # a diverged calibration must not stop the report
    k = _thin(len(t), 5000)
    ax_t.plot(t[k], r[k], ls="none", marker=".", ms=1.2, color=style["color"], rasterized=True)
    ax_t.set_ylabel(label)
    ax_t.yaxis.set_major_locator(MaxNLocator(4))
    fin = r[np.isfinite(r)]
    if len(fin) and np.ptp(fin) < np.finfo(float).max / 4:
        ax_h.hist(fin, bins=bins, orientation="horizontal", color=BAND, linewidth=0)
    ax_h.tick_params(labelleft=False)
    ax_h.xaxis.set_major_locator(MaxNLocator(2))


def trace_and_rank(ax_trace, ax_rank, chains, label, bins=10):
    """Trace (every chain) and rank histograms (one step line per chain).

    Parameters
    ----------
    chains : ndarray (C, n)
    """
    from scipy.stats import rankdata

    C, n = chains.shape
    k = _thin(n, 1500)
    for c in range(C):
        st = sensor_style(c)
        ax_trace.plot(k, chains[c, k], color=st["color"], lw=0.4, alpha=0.8, rasterized=True)
    ax_trace.set_ylabel(label)
    ax_trace.yaxis.set_major_locator(MaxNLocator(3))
    ax_trace.ticklabel_format(axis="y", useOffset=False)
    ranks = rankdata(chains.reshape(-1)).reshape(C, n)
    edges = np.linspace(0.5, C * n + 0.5, bins + 1)
    top = 2.0 * n / bins
    for c in range(C):
        st = sensor_style(c)
        h, _ = np.histogram(ranks[c], edges)
        ax_rank.stairs(h, edges, color=st["color"], ls=st["linestyle"], lw=0.9)
        top = max(top, 1.05 * h.max())
    ax_rank.axhline(n / bins, color=MID, lw=0.6, ls=":")
    ax_rank.set_ylim(0.0, top)
    ax_rank.set_yticks([])
    ax_rank.xaxis.set_major_locator(MaxNLocator(3))


def pair_plot(fig, gs, samples, labels):
    """A corner plot: histograms on the diagonal, scatter of draws below it.

    Parameters
    ----------
    fig : Figure
    gs : GridSpec with P x P cells
    samples : ndarray (D, P)
    labels : list of str (P)
    """
    P = samples.shape[1]
    axes = np.empty((P, P), dtype=object)
    for i in range(P):
        for j in range(i + 1):
            ax = fig.add_subplot(gs[i, j])
            axes[i, j] = ax
            xi, xj = samples[:, i], samples[:, j]
            if i == j:
                ax.hist(xj, bins=30, color=BAND, edgecolor=INK, linewidth=0.3,
                        histtype="stepfilled")
            else:
                ax.scatter(xj, xi, s=0.8, color=INK, alpha=0.35, linewidths=0, rasterized=True)
                r = np.corrcoef(xj, xi)[0, 1] if np.std(xj) > 0 and np.std(xi) > 0 else np.nan
                ax.text(0.04, 0.92, f"r={r:+.2f}", transform=ax.transAxes, fontsize=6,
                        va="top", bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5})
            ax.xaxis.set_major_locator(MaxNLocator(3))
            if i == j:
                ax.set_yticks([])
            else:
                ax.yaxis.set_major_locator(MaxNLocator(3))
            ax.tick_params(labelsize=6, pad=1.5)
            if i < P - 1:
                ax.tick_params(labelbottom=False)
            else:
                ax.set_xlabel(labels[j], fontsize=7)
                for t in ax.get_xticklabels():
                    t.set_rotation(45)
            if j > 0 or i == 0:
                ax.tick_params(labelleft=False)
            else:
                ax.set_ylabel(labels[i], fontsize=7)
    # align ranges down each column
    for j in range(P):
        lo, hi = np.min(samples[:, j]), np.max(samples[:, j])
        if hi > lo:
            pad = 0.05 * (hi - lo)
            for i in range(j, P):
                axes[i, j].set_xlim(lo - pad, hi + pad)
                if i != j:
                    ylo, yhi = np.min(samples[:, i]), np.max(samples[:, i])
                    if yhi > ylo:
                        p = 0.05 * (yhi - ylo)
                        axes[i, j].set_ylim(ylo - p, yhi + p)
    return axes


def tensor_series(ax, t, line, lo=None, hi=None, floor_sd=None, label=""):
    """One tensor element against time: dots, its credible band, the noise sd (dashed)."""
    k = _thin(len(t), 1500)
    if lo is not None:
        ax.fill_between(t[k], lo[k], hi[k], color=BAND, linewidth=0, rasterized=True)
    ax.plot(t[k], line[k], ls="none", marker=".", ms=1.3, color=INK, rasterized=True)
    if floor_sd is not None and np.isfinite(floor_sd):
        for s in (-floor_sd, floor_sd):
            ax.axhline(s, color=INK, ls="--", lw=0.7)
    ax.set_ylabel(label)
    ax.yaxis.set_major_locator(MaxNLocator(4))


def band_width(ax, t, half, floor_sd=None):
    """Half-width of the calibration band per epoch (dots) beside the noise sd (dashed)."""
    k = _thin(len(t), 1500)
    ax.plot(t[k], half[k], ls="none", marker=".", ms=1.3, color=INK, rasterized=True)
    top = float(np.max(half)) if len(half) else 1.0
    if floor_sd is not None and np.isfinite(floor_sd):
        ax.axhline(floor_sd, color=INK, ls="--", lw=0.7)
        top = max(top, float(floor_sd))
    ax.set_ylim(0.0, 1.1 * top if top > 0 else 1.0)
    ax.yaxis.set_major_locator(MaxNLocator(3))


def residual_dots(ax, names, raw, calibrated, noise):
    """Per sensor: raw (open) and calibrated (filled) residual RMS, noise sd (bar), log scale."""
    y = np.arange(len(names))[::-1]
    for yy, r, c, n in zip(y, raw, calibrated, noise, strict=True):
        ax.plot([c, r], [yy, yy], color=MID, lw=0.8)
        ax.plot(r, yy, marker="o", mfc="white", mec=INK, ms=6, ls="none")
        ax.plot(c, yy, marker="o", color=INK, ms=6, ls="none")
        if np.isfinite(n):
            ax.plot(n, yy, marker="|", color=INK, ms=12, mew=1.5, ls="none")
    ax.set_xscale("log")
    ax.set_yticks(y)
    ax.set_yticklabels(names)
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.set_xlabel("total-field residual RMS (nT, log scale)")
    ax.plot([], [], marker="o", mfc="white", mec=INK, ls="none", label="raw")
    ax.plot([], [], marker="o", color=INK, ls="none", label="calibrated")
    ax.plot([], [], marker="|", color=INK, ms=10, mew=1.5, ls="none", label="noise sd")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)


def intervals(ax, rows, labels, styles=None, unit=""):
    """Horizontal intervals: a median dot and a 90 % bar per row.

    Parameters
    ----------
    rows : list of (median, lo, hi)
    labels : list of str
    """
    y = np.arange(len(rows))[::-1]
    for k, ((m, lo, hi), yy) in enumerate(zip(rows, y, strict=True)):
        st = (styles or [sensor_style(k)])[k % len(styles or [0])]
        ax.plot([lo, hi], [yy, yy], color=st["color"], lw=2.0, solid_capstyle="butt")
        ax.plot(m, yy, marker=st["marker"], color=st["color"], mfc="white", ms=5, mew=1.2)
    ax.set_yticks(y)
    ax.set_yticklabels(labels)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.xaxis.set_major_locator(MaxNLocator(3))
    if unit:
        ax.set_xlabel(unit)


def cell_map(ax, values, limit, label=""):
    """Values per equal-area direction cell on a Mollweide map (blank where NaN).

    Parameters
    ----------
    ax : Axes with ``projection="mollweide"``
    values : sequence of float (N_BANDS * N_SECTORS)
        One value per cell of :func:`bayescal.calib.coverage.cell_index`.
    limit : float
        The colour scale runs from ``-limit`` to ``+limit``.
    label : str
        The colour bar's label.
    """
    v = np.asarray(values, float).reshape(N_BANDS, N_SECTORS)
    lon = np.linspace(-np.pi, np.pi, N_SECTORS + 1)
    lat = np.arcsin(np.linspace(-1.0, 1.0, N_BANDS + 1))
    sub = 8
    lon_f = np.linspace(-np.pi, np.pi, N_SECTORS * sub + 1)
    lat_f = np.arcsin(np.linspace(-1.0, 1.0, N_BANDS * sub + 1))
    vf = np.repeat(np.repeat(v, sub, axis=0), sub, axis=1)
    mesh = ax.pcolormesh(lon_f, lat_f, np.ma.masked_invalid(vf), cmap="RdBu_r", vmin=-limit,
                         vmax=limit, linewidth=0, shading="flat", rasterized=True)
    dense = np.linspace(-np.pi / 2, np.pi / 2, 100)
    for lo in lon:
        ax.plot(np.full_like(dense, lo), dense, color="#8c8c8c", lw=0.4)
    dense = np.linspace(-np.pi, np.pi, 200)
    for la in lat[1:-1]:
        ax.plot(dense, np.full_like(dense, la), color="#8c8c8c", lw=0.4)
    for lab, d in zip(DIRECTION_LABELS[:6], DIRECTIONS[:6], strict=True):
        lo, la = np.arctan2(d[1], d[0]), np.arcsin(d[2])
        ax.annotate(lab, (lo, la), ha="center", va="center", fontsize=6.5,
                    bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.3, "alpha": 0.7})
    ax.set_xticklabels([])
    ax.set_yticklabels([])
    ax.grid(False)
    cb = ax.figure.colorbar(mesh, ax=ax, orientation="vertical", fraction=0.03, pad=0.02)
    cb.set_label(label, fontsize=7)
    cb.ax.tick_params(labelsize=6.5)
    return mesh

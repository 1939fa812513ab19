"""A4 PDF documents laid out top to bottom: headings, text, tables and plot grids.

A thin layer over matplotlib's PdfPages. :class:`PdfDoc` fixes the metadata
(title, author, subject and a creation date passed in, so the same input gives
the same bytes) and the style (TrueType fonts so the text can be searched and
extracted, print-sized type, grey-scale-safe ink). :class:`Page` keeps a cursor
measured in inches from the top, so blocks never overlap: each call places its
block below the previous one and moves the cursor past it.
"""

from __future__ import annotations

import datetime as _dt
import textwrap

import matplotlib
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from bayescal._version import __version__

__all__ = ["A4", "STYLE", "Page", "PdfDoc", "fixed_date"]

A4 = (8.27, 11.69)  # inches, portrait
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 0.75, 0.6, 0.6, 0.7
TEXT_W = A4[0] - MARGIN_L - MARGIN_R
SHADE = "#ececec"
MIN_PLOT_H = 0.3  # inches of plot area per grid row, at least

STYLE = {
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "font.family": "DejaVu Sans",
    "font.size": 8.5,
    "axes.titlesize": 9,
    "axes.labelsize": 8.5,
    "xtick.labelsize": 7.5,
    "ytick.labelsize": 7.5,
    "legend.fontsize": 7.5,
    "lines.linewidth": 0.9,
    "axes.linewidth": 0.6,
    "axes.grid": True,
    "grid.color": "#d0d0d0",
    "grid.linewidth": 0.4,
    "axes.axisbelow": True,
    "savefig.dpi": 150,
    "path.simplify": True,
}

FIXED_DATE = _dt.datetime(2000, 1, 1, tzinfo=_dt.UTC)


def fixed_date(text=None):
    """A timezone-aware datetime from an ISO date or time text, else a fixed date.

    The PDF creation date must not be "now", or the same calibration would
    give different bytes on every run.
    """
    if text:
        try:
            d = _dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
            return d if d.tzinfo else d.replace(tzinfo=_dt.UTC)
        except ValueError:
            pass
    return FIXED_DATE


class PdfDoc:
    """A PDF of A4 portrait pages with fixed metadata; use as a context manager.

    Parameters
    ----------
    path : str
    title, subject : str
        Document metadata, and the running header of every page.
    date : datetime.datetime
        The creation date written into the file.
    date_text : str, optional
        The date shown in the running header (default: ``date`` as YYYY-MM-DD).
    keywords : str, optional
        The PDF's Keywords (the report carries ``bayescal-run-id:<id>`` there).
    """

    def __init__(self, path, title, subject, date=FIXED_DATE, date_text=None, keywords=None):
        self.path = path
        self.keywords = keywords
        self.title = title
        self.subject = subject
        self.date = date
        self.date_text = date_text or date.strftime("%Y-%m-%d")
        self.pages = 0
        self._pdf = None
        self._rc = None

    def __enter__(self):
        self._rc = matplotlib.rc_context(STYLE)
        self._rc.__enter__()
        self._pdf = PdfPages(self.path, metadata={
            "Title": self.title, "Author": "bayescal", "Subject": self.subject,
            "Creator": f"bayescal {__version__}", "CreationDate": self.date,
            "ModDate": self.date, **({"Keywords": self.keywords} if self.keywords else {}),
        })
        return self

    def __exit__(self, *exc):
        try:
            self._pdf.close()
        finally:
            self._rc.__exit__(*exc)
        return False

    def page(self, heading=None):
        """A new page with the running header and, optionally, a heading."""
        self.pages += 1
        p = Page(self, self.pages)
        if heading:
            p.heading(heading)
        return p

    def add(self, page):
        """Write a finished page into the file."""
        self._pdf.savefig(page.fig)

    def table(self, page, heading, header, rows, widths, size=7.5, **kw):
        """:meth:`Page.table` split over as many pages as it needs; returns the last page."""
        row_h = kw.pop("row_h", None) or size * 1.75 / 72
        rows = list(rows)
        while True:
            fit = int((page.remaining - 0.2 - (row_h if header is not None else 0)) // row_h)
            if fit >= len(rows) or fit >= 3:
                chunk, rows = rows[:max(fit, 0)], rows[max(fit, 0):]
                page.table(header, chunk, widths, size=size, row_h=row_h, **kw)
                if not rows:
                    return page
            page = self.ensure(page, 1e9, heading)

    def ensure(self, page, need, heading):
        """``page`` if it has ``need`` inches left, else a new page (the old one is written)."""
        if page.remaining >= need:
            return page
        self.add(page)
        return self.page(heading + " (continued)")


class Page:
    """One A4 page with a cursor ``y`` in inches from the top edge."""

    def __init__(self, doc, number):
        self.doc = doc
        self.fig = Figure(figsize=A4)
        self.y = MARGIN_T
        f = self.fig
        f.text(MARGIN_L / A4[0], 1 - 0.38 / A4[1], f"bayescal · {doc.title}", fontsize=7,
               color="#555555", va="baseline")
        f.text(1 - MARGIN_R / A4[0], 1 - 0.38 / A4[1], doc.date_text,
               fontsize=7, color="#555555", ha="right", va="baseline")
        self.rule(0.45, lw=0.5)
        f.text(0.5, 0.35 / A4[1], f"page {number}", fontsize=7, ha="center", color="#555555")

    # geometry -------------------------------------------------------------
    @staticmethod
    def fx(x_in):
        """Figure fraction of a distance in inches from the left edge."""
        return x_in / A4[0]

    @staticmethod
    def fy(y_in):
        """Figure fraction of a distance in inches from the top edge."""
        return 1.0 - y_in / A4[1]

    @property
    def remaining(self):
        """Inches left above the bottom margin."""
        return A4[1] - MARGIN_B - self.y

    def space(self, h=0.12):
        """Move the cursor down by ``h`` inches."""
        self.y += h

    def rule(self, y_in=None, lw=0.6):
        """A horizontal line across the text width at ``y_in`` (the cursor by default)."""
        y = self.fy(self.y if y_in is None else y_in)
        self.fig.add_artist(Line2D([self.fx(MARGIN_L), self.fx(A4[0] - MARGIN_R)], [y, y],
                                   lw=lw, color="black", transform=self.fig.transFigure))

    # text -----------------------------------------------------------------
    def heading(self, text, size=14):
        """A bold heading."""
        self.text(text, size=size, weight="bold", after=0.08)

    @staticmethod
    def _lines(text, size, wrap=True, indent=0.0):
        chars = max(20, int((TEXT_W - indent) * 72 / (0.56 * size)))
        lines = []
        for para in str(text).split("\n"):
            lines += textwrap.wrap(para, chars) if wrap and para else [para]
        return lines

    def text_height(self, text, size=8.5, after=0.04):
        """Inches that :meth:`text` would take."""
        return len(self._lines(text, size)) * size * 1.32 / 72 + after

    def text(self, text, size=8.5, weight="normal", wrap=True, indent=0.0, color="black",
             after=0.04, family=None):
        """A paragraph, wrapped to the text width; returns the number of lines."""
        lines = self._lines(text, size, wrap, indent)
        lh = size * 1.32 / 72
        for line in lines:
            self.y += lh
            self.fig.text(self.fx(MARGIN_L + indent), self.fy(self.y - 0.25 * lh), line,
                          fontsize=size, weight=weight, color=color, va="baseline",
                          family=family)
        self.y += after
        return len(lines)

    def big(self, text, size=30, color="black", boxed=False):
        """A large line of text centred on the page (verdicts)."""
        h = size * 1.5 / 72
        self.y += h
        kw = {}
        if boxed:
            kw["bbox"] = {"boxstyle": "square,pad=0.35", "facecolor": "white",
                          "edgecolor": color, "linewidth": 2.0}
        self.fig.text(0.5, self.fy(self.y - 0.33 * h), text, fontsize=size, weight="bold",
                      ha="center", va="center", color=color, **kw)
        self.y += 0.1

    # tables ---------------------------------------------------------------
    def table(self, header, rows, widths, align=None, size=7.5, row_h=None, bold=()):
        """A booktabs-style table across the text width.

        Parameters
        ----------
        header : list of str or None
            Column headings (None: no heading row).
        rows : list of list of str
        widths : list of float
            Column widths as fractions of the text width.
        align : str, optional
            One of ``l``, ``r``, ``c`` per column (default: first left, others right).
        bold : collection of int
            Rows (0-based) to set in bold.
        """
        ncol = len(widths)
        align = align or "l" + "r" * (ncol - 1)
        row_h = row_h or size * 1.75 / 72
        x0 = MARGIN_L
        edges = [x0]
        for w in widths:
            edges.append(edges[-1] + w * TEXT_W)
        pad = 0.05

        def put(y_mid, cells, weight):
            for j, s in enumerate(cells):
                a = align[j]
                if a == "l":
                    x, ha = edges[j] + pad, "left"
                elif a == "r":
                    x, ha = edges[j + 1] - pad, "right"
                else:
                    x, ha = 0.5 * (edges[j] + edges[j + 1]), "center"
                self.fig.text(self.fx(x), self.fy(y_mid), s, fontsize=size, ha=ha,
                              va="center", weight=weight)

        self.rule(lw=0.8)
        if header is not None:
            put(self.y + row_h / 2, header, "bold")
            self.y += row_h
            self.rule(lw=0.5)
        for i, r in enumerate(rows):
            if i % 2 == 1:
                self.fig.add_artist(Rectangle(
                    (self.fx(edges[0]), self.fy(self.y + row_h)), (edges[-1] - edges[0]) / A4[0],
                    row_h / A4[1], transform=self.fig.transFigure, facecolor=SHADE,
                    edgecolor="none", zorder=-1))
            put(self.y + row_h / 2, r, "bold" if i in bold else "normal")
            self.y += row_h
        self.rule(lw=0.8)
        self.y += 0.12

    # plots ----------------------------------------------------------------
    def grid(self, height, nrows=1, ncols=1, pad_left=0.55, pad_bottom=0.42, pad_top=0.22,
             pad_right=0.1, hspace=0.45, wspace=0.3, **kw):
        """A grid of axes in the next ``height`` inches; returns the GridSpec.

        The height is raised, when needed, to leave at least :data:`MIN_PLOT_H`
        inches of plot between the pads (a one-sensor array asks for very
        little), so the grid is never empty or upside down.
        """
        height = max(float(height), pad_top + pad_bottom + MIN_PLOT_H * max(1, nrows))
        top, bottom = self.y + pad_top, self.y + height - pad_bottom
        gs = self.fig.add_gridspec(
            nrows, ncols, left=self.fx(MARGIN_L + pad_left), right=self.fx(A4[0] - MARGIN_R
                                                                          - pad_right),
            top=self.fy(top), bottom=self.fy(bottom), hspace=hspace, wspace=wspace, **kw)
        self.y += height
        return gs

    def axes(self, height, nrows=1, ncols=1, squeeze=True, sharex=False, sharey=False, **kw):
        """Axes in a grid of the next ``height`` inches (see :meth:`grid`)."""
        gs = self.grid(height, nrows, ncols, **kw)
        return gs.subplots(squeeze=squeeze, sharex=sharex, sharey=sharey)

"""The one status helper (:mod:`bayescal._status`) used by acquire, apply, batch and the sampler."""

import io

import numpy as np

from bayescal._status import PlainStatus, Progress, StatusLine
from bayescal.acquire import status as acquire_status
from bayescal.bayes.sampler import run_until_converged


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_acquire_uses_the_same_status_line():
    assert acquire_status.StatusLine is StatusLine
    assert acquire_status.PlainStatus is PlainStatus


def test_progress_to_a_log_is_one_line_per_step():
    out = io.StringIO()
    bar = Progress("apply", total=3, unit="chunks", stream=out)
    for _ in range(3):
        bar.step(1, note="ok")
    bar.close("done")
    lines = out.getvalue().splitlines()
    assert lines[:3] == [f"apply: {k} of 3 chunks ({round(100 * k / 3)} %){_tail(lines[k - 1])}"
                         for k in (1, 2, 3)]
    assert lines[-1] == "apply: done"
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()


def _tail(line):
    # the rate and the note after the fraction
    return line[line.index(")") + 1:]


def test_progress_on_a_terminal_redraws_one_line_through_status_line():
    out = _Tty()
    bar = Progress("batch", total=2, unit="builds", stream=out)
    bar.step(1)
    bar.step(1)
    bar.close()
    text = out.getvalue()
    assert text.startswith("\r[") and "\x1b[K" in text
    assert text.count("\n") == 1 and text.endswith("\n")
    assert "2 of 2 builds (100 %)" in text


def test_disabled_progress_prints_nothing():
    out = _Tty()
    bar = Progress("x", stream=out, enabled=False)
    bar.step(5)
    bar.close("note")
    assert out.getvalue() == ""


def test_sampler_reports_each_convergence_check_through_progress():
    out = io.StringIO()
    bar = Progress("sampling", unit="steps", stream=out)
    cov = np.diag([1.0, 4.0])

    def log_prob(p):
        return -0.5 * np.sum(p ** 2 / np.diag(cov), axis=1)

    res = run_until_converged(log_prob, np.zeros(2), cov, ["a", "b"], seed=1, chunk=200,
                              max_seconds=20, ess_min=100, progress=bar)
    lines = [ln for ln in out.getvalue().splitlines() if ln]
    assert len(lines) >= 1 and all(ln.startswith("sampling: ") for ln in lines)
    assert f"R-hat {res.rhat_max:.3f}" in lines[-1]
    assert f"{res.steps:,.0f} steps" in lines[-1]

"""Every ``--help`` option says what it is, with its unit and default, in one style.

The style: a description, then one parenthesised part at the end holding the
unit (when there is one) and ``default: X`` or ``required``, e.g.
``white noise sd per axis (nT; default: 1)``.
"""

from __future__ import annotations

import re

import pytest

from bayescal.cli import VERBS, build_parser

#: verbs whose options another engineer owns (issue 10: apply's outputs); checked when they comply
OWNED_ELSEWHERE = set()
STYLE = re.compile(r"\((?:[^()]*; )?(?:default: .+|required)\)$")


def _actions(verb):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    return [a for a in sub.choices[verb]._actions if a.dest != "help"]


@pytest.mark.parametrize("verb", sorted(set(VERBS) - OWNED_ELSEWHERE))
def test_every_option_has_unit_and_default_in_one_style(verb):
    bad = [(a.option_strings or [a.dest], a.help) for a in _actions(verb)
           if not (a.help and STYLE.search(" ".join(a.help.split())))]
    assert bad == []


def test_style_rejects_a_help_without_default():
    assert not STYLE.search("number of epochs")
    assert not STYLE.search("noise (default 1)")
    assert STYLE.search("noise sd (nT; default: 1)")
    assert STYLE.search("array file (required)")

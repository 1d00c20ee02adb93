"""Every ``itire`` subcommand's --help reads as plain text and documents every option."""

from __future__ import annotations

import argparse

import pytest

from itire.cli import COMMANDS, build_parser


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


@pytest.mark.parametrize("name", COMMANDS)
def test_help_is_plain_text_and_every_option_has_a_help_text(name):
    sp = _subparsers()[name]
    text = sp.format_help()
    assert "`" not in text  # no raw reStructuredText markup
    undocumented = [a.option_strings or [a.dest] for a in sp._actions if not a.help]
    assert not undocumented, undocumented

"""How the commands' ``--help`` shows defaults (a leaf: the CLI commands and the bench commands use it)."""
from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter, without its noise: no "(default: None)" for an option that has no
    default value, and nothing added to a help text that already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is argparse.SUPPRESS or "default" in text:
            return action.help
        return super()._get_help_string(action)

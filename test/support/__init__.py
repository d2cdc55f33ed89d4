"""Helper modules the tests import (``from support.cli import run_cli``); no tests live here."""

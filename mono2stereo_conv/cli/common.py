"""What every command shares: turning errors into one-line messages with the right exit code."""

from __future__ import annotations

import click

from ..errors import ConfigError, M2SError, WeightsError, describe_unexpected

USAGE_EXIT = 2  # bad usage, settings or missing weights: nothing was attempted


class UsageProblem(click.ClickException):
    """A settings or weights problem: one line, exit 2 (as click's own usage errors)."""

    exit_code = USAGE_EXIT


def run_reporting_errors(func):
    """Run ``func()``; the package's own errors become a one-line error (exit 2 for settings and weights, 1 for
    the rest); anything else is a bug: a one-line error too (exit 1), its traceback logged with ``-v``."""
    try:
        return func()
    except (ConfigError, WeightsError) as exc:
        raise UsageProblem(str(exc)) from None
    except M2SError as exc:
        raise click.ClickException(str(exc)) from None
    except (click.ClickException, click.Abort, click.exceptions.Exit):
        raise
    except Exception as exc:  # noqa: BLE001 - the last line of defence of a command: one line, not a traceback
        raise click.ClickException(describe_unexpected(exc)) from None

"""What every command shares: turning errors into one-line messages with the right exit code."""

from __future__ import annotations

import sys
from collections.abc import Callable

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


def run_jobs(run: Callable[[], list]) -> int:
    """Run a batch (``run()`` returns its reports, printing each as it is known); returns the exit code. Settings
    and weights problems are one line (exit 2), an interrupt asks for ``--resume`` (130), a bug is one line (1)."""
    try:
        reports = run()
    except M2SError as exc:
        click.echo(f"Error: {exc}", err=True)
        return USAGE_EXIT
    except KeyboardInterrupt:
        click.echo("interrupted: run the same command with --resume to continue", err=True)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug: one line (m2s -v logs the traceback)
        click.echo(f"Error: {describe_unexpected(exc)}", err=True)
        return 1
    return exit_code_of(reports)


def print_report(rep) -> None:
    from tqdm.auto import tqdm

    tqdm.write(rep.summary(), file=sys.stderr if rep.status == "failed" else sys.stdout)
    for w in rep.warnings:
        tqdm.write(f"  warning: {w}", file=sys.stderr)


def exit_code_of(reports) -> int:
    """Print the batch's summary line (several files) and return its exit code."""
    from ..batch import exit_code, summary_line

    line = summary_line(reports)
    if line:
        click.echo(line)
    return exit_code(reports)

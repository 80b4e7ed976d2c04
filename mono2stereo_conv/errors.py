"""Exceptions raised by mono2stereo_conv.

Every error carries a one-line, actionable message: which file or argument, what is wrong, what to do.
"""

from __future__ import annotations


class M2SError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(M2SError, ValueError):
    """The input file or frames cannot be used (missing, not a video, no video stream, zero frames, …)."""


class OutputError(M2SError, OSError):
    """The output cannot be written (unwritable folder, output equal to input, unsupported combination)."""


class ConfigError(M2SError, ValueError):
    """A configuration value, preset or pipeline spec is invalid (unknown key, bad value)."""


class WeightsError(M2SError, RuntimeError):
    """Model weights are missing, corrupt or do not match the expected layout."""


class CheckpointMismatchError(WeightsError):
    """A checkpoint's keys or shapes do not match the module that should load it.

    Attributes:
        missing: keys the module needs that the checkpoint lacks.
        unexpected: keys the checkpoint has that are neither used nor in the named skip list.
        mismatched: (key, checkpoint shape, module shape) triples.
    """

    def __init__(self, what: str, missing=(), unexpected=(), mismatched=(), hint: str = ""):
        self.missing = list(missing)
        self.unexpected = list(unexpected)
        self.mismatched = list(mismatched)
        parts = [f"{what}: checkpoint does not match the module layout"]
        if self.missing:
            parts.append(f"{len(self.missing)} missing key(s), e.g. {', '.join(self.missing[:5])}")
        if self.unexpected:
            parts.append(f"{len(self.unexpected)} unexpected key(s), e.g. {', '.join(self.unexpected[:5])}")
        if self.mismatched:
            shown = ", ".join(f"{k} {tuple(a)} vs {tuple(b)}" for k, a, b in self.mismatched[:5])
            parts.append(f"{len(self.mismatched)} shape mismatch(es), e.g. {shown}")
        if hint:
            parts.append(hint)
        super().__init__("; ".join(parts))


def describe_unexpected(exc: BaseException) -> str:
    """The one line for an exception that is not one of the package's errors (a bug); logs its traceback at debug
    level (``m2s -v`` shows it)."""
    import logging

    logging.getLogger("mono2stereo_conv").debug("traceback of the unexpected error", exc_info=exc)
    return (f"unexpected {type(exc).__name__}: {exc} (a bug: please report it with the output of the same command "
            f"run as `m2s -v ...`, which shows the traceback)")

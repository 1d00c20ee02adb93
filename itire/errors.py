"""The exception tree. Every error itire raises on purpose derives from :class:`ItireError`.

Leaves also inherit the matching stdlib type so that callers may catch either. The CLI
turns an ``ItireError`` into a one-line message and exit code ``exit_code`` (2 for bad
input or usage); anything else is a bug and shows a traceback.
"""

from __future__ import annotations


class ItireError(Exception):
    """Root of all itire errors."""

    exit_code = 1


class InputError(ItireError, ValueError):
    """Bad user input: a file, a field, a frame or an argument. Exit code 2."""

    exit_code = 2


class ConfigError(InputError):
    """A configuration or tire file that is invalid; the message names the key path."""


class DataError(InputError):
    """A data file (strain CSV, CAN log) that cannot be used; names the file and column/row."""


class MissingExtraError(InputError):
    """An optional dependency is not installed; the message says which extra installs it. Exit 2."""


def require(module: str, extra: str, purpose: str, alternative: str = ""):
    """Import and return ``module``; if it is missing, a :class:`MissingExtraError` naming the extra.

    ``purpose`` (plural: "the report's figures") and ``alternative`` (" (or --no-figures)")
    make the one-line message.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{purpose} need {module.split('.')[0]}, which is not installed:"
            f" pip install 'itire[{extra}]'{alternative}"
        ) from None


class ModelError(ItireError, ArithmeticError):
    """The physical model cannot be evaluated for the given parameters."""


class EstimationError(ItireError):
    """A revolution or record cannot be estimated (too short, no peaks, flat signal)."""

    exit_code = 2


class DaqError(ItireError):
    """Acquisition failed: bus unavailable, interface vanished beyond retries."""


class StorageError(ItireError):
    """The database cannot be reached or written."""

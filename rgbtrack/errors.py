"""The project's user-facing errors: one base class, caught in one place by every ``python -m rgbtrack.X``.

Each message is one line that names the file or config key and the problem; the entry points print it
instead of a traceback (``main_guard``).
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator

from omegaconf.errors import MissingMandatoryValue


class RgbtrackError(ValueError):
    """Bad input a user can fix (a file, a folder, a config value); the message is one line."""


class ConfigError(RgbtrackError):
    """A config value of the wrong type or out of range; the message names its key."""


# Errors of the file system name the path: a user can fix them too, so one line, no traceback.
USER_ERRORS = (RgbtrackError, FileNotFoundError, FileExistsError, PermissionError, NotADirectoryError,
               IsADirectoryError)


def fail(prog: str, error: BaseException) -> None:
    """Exit with one line naming the problem instead of a traceback."""
    msg = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    sys.exit(f"{prog}: error: {msg}")


@contextlib.contextmanager
def main_guard(prog: str) -> Iterator[None]:
    """The one place every entry point turns the project's user-facing errors into a one-line exit."""
    try:
        yield
    except MissingMandatoryValue as e:  # a ``???`` key of the config left out on the command line
        fail(prog, ConfigError(f"{e.full_key}: required, give {e.full_key}=VALUE"))
    except USER_ERRORS as e:
        logging.getLogger(f"rgbtrack.{prog}").debug("user error", exc_info=True)
        fail(prog, e)

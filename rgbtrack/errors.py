"""The project's user-facing errors: one base class, caught in one place by every ``python -m rgbtrack.X``.

Each message is one line that names the file or config key and the problem; the entry points print it
instead of a traceback (``rgbtrack.cli.main_guard``).
"""


class RgbtrackError(ValueError):
    """Bad input a user can fix (a file, a folder, a config value); the message is one line."""


class ConfigError(RgbtrackError):
    """A config value of the wrong type or out of range; the message names its key."""

"""The project's small exception tree (STYLE.md 8).

Every error that crosses a boundary (a config file, a wire message, a serial port) is one of
these, raised ``from`` the library error that caused it, with a one-line message that names the
field or byte at fault.
"""


class TcrError(Exception):
    """Base of every error tcr-fleet raises on purpose."""


class ConfigError(TcrError, ValueError):
    """A scenario, robot or formation file (or a parameter object) is invalid."""


class PlanningError(TcrError, ValueError):
    """A path or speed profile cannot be built from the parameters given."""

"""The one exception family of shgrad's core.

Callers (operators, the command line) catch ShgradError and turn it into a
report in exactly one place. The input errors also subclass the builtin
ValueError/TypeError, so plain-Python users can catch what they expect.
"""


class ShgradError(Exception):
    """Base class of every error shgrad raises on purpose."""


class InvalidInputError(ShgradError, ValueError):
    """An argument has the right type but a bad value: NaN, wrong shape, a degenerate polygon."""


class InvalidTypeError(ShgradError, TypeError):
    """An argument has the wrong type or dtype."""


class Cancelled(ShgradError):
    """The work was cancelled through its job before it finished; no result was produced."""


class NativeModuleMissing(ShgradError, ImportError):
    """The compiled shgrad_native module is not installed or does not load."""

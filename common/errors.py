"""User-facing errors: each message says what was wrong and how to fix it."""


class TeleopError(ValueError):
    """Base of the errors the command line reports without a traceback."""


class ScenarioError(TeleopError):
    """A scenario file or override is wrong."""


class RunError(TeleopError):
    """A folder or file is not a reviewable run."""

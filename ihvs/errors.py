"""The error types every part of ihvs raises for conditions a user can act on.

Each message names the problem and the fix; the CLI prints it without a traceback.
"""


class IhvsError(Exception):
    """Base of every error ihvs raises on purpose."""


class ConfigError(IhvsError):
    """A config file is missing, malformed, or asks for something impossible or unsafe."""


class DataError(IhvsError):
    """A dataset is missing, truncated, corrupt, or does not fit what uses it."""


class CheckpointError(IhvsError):
    """A model file is missing, corrupt, foreign, or does not fit the cell it is used with."""


class CalibrationError(IhvsError):
    """A calibration could not measure what it needs: the view, the scene or the motion is not as
    it requires."""


class ControlError(IhvsError):
    """The control loop stopped the arm on purpose (overruns, divergence, guard refusal)."""


class GuardError(ControlError):
    """The out-of-distribution guard refused to go on: the images do not look like the training
    data (an unfamiliar product, a bad grip, a scene the model never saw). ``view`` says which
    camera ("inhand" or "hand"), ``signals`` what it measured, ``exceeded`` which were too high."""

    def __init__(self, message: str, view: str = "", signals: dict | None = None, exceeded: list[str] | None = None):
        super().__init__(message)
        self.view = view
        self.signals = signals or {}
        self.exceeded = exceeded or []

"""The one root exception class of the package and its few specialisations."""


class NullspaceBalanceError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(NullspaceBalanceError):
    """Invalid configuration: names the field and what is accepted."""


class DesignError(NullspaceBalanceError):
    """A controller or observer cannot be designed from the given parameters (refused before start)."""


class SimulationError(NullspaceBalanceError):
    """The physics diverged or MuJoCo raised a warning that invalidates the run."""


class ScenarioTooShortError(ConfigError):
    """A `--duration` too short for the scenario's scripted events (names the minimum)."""


class NotResetError(NullspaceBalanceError):
    """A stateful block (IK, supervisor, estimator) was stepped before its `reset()`."""


class IkInputError(NullspaceBalanceError, ValueError):
    """Invalid IK input at construction time: bad shape, non-finite value, unknown solver name."""


class IdentificationError(NullspaceBalanceError):
    """An identification experiment cannot run or its data do not determine the model."""

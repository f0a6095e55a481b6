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


class OutputError(NullspaceBalanceError):
    """An output location cannot be used: names the path and the problem (checked before a run)."""


class LogFormatError(NullspaceBalanceError):
    """A streamed log got a sample whose signals differ from its first sample's."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM ended a run. A `KeyboardInterrupt` (not an error of the package): no
    `except Exception` swallows it, and code that handles Ctrl+C handles SIGTERM the same way."""

    def __init__(self, signal_number: int, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_number = signal_number
        self.signal_name = signal_name

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM)."""
        return 128 + self.signal_number

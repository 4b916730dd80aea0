"""Typed faults of the Kawasaki driver. Every message says what happened and what to do next."""

from __future__ import annotations

from drivers.kawasaki.krnx_codes import describe


def _rebuild(cls: type[KawasakiError], args: tuple[object, ...],
             state: dict[str, object]) -> KawasakiError:
    error = cls.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error


class KawasakiError(Exception):
    """Base class of every fault raised by `drivers.kawasaki`."""

    def __reduce__(self) -> tuple[object, ...]:
        # subclasses take their own constructor arguments: rebuild from args and attributes,
        # so faults cross a process boundary (the RT process) intact
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


class ProtocolError(KawasakiError):
    """The command channel received a reply that breaks PROTOCOL.md; the link is reset."""


class CommandTimeoutError(KawasakiError):
    """The controller did not answer in time; the link is reset."""


class LinkDownError(KawasakiError):
    """The command channel is not connected and reconnecting failed."""


class CommandRejectedError(KawasakiError):
    """The controller answered ERR: a well-formed refusal (bad state, bad argument, AS error)."""

    def __init__(self, command: str, code: int, message: str) -> None:
        super().__init__(f"controller refused {command}: ERR {code} {message}")
        self.command = command
        self.code = code
        self.message = message


class KrnxError(KawasakiError):
    """A KRNX call returned an error code (KRNX_E_…)."""

    def __init__(self, function: str, code: int, detail: str = "") -> None:
        text = f"{function} returned {describe(code)}"
        super().__init__(f"{text}: {detail}" if detail else text)
        self.function = function
        self.code = code


class NotReadyError(KawasakiError):
    """The robot is not in a state that allows the request (E-stop, error, motors off, …)."""


class RecipeRejectedError(KawasakiError):
    """The stream layer's independent check refused the recipe before anything moved."""


class PoseMismatchError(KawasakiError):
    """The robot is not at the start pose the trial expects."""


class KinematicsError(KawasakiError):
    """A target pose is out of reach or too close to a singularity."""


class StreamFault(KawasakiError):  # noqa: N818 - a family name; the leaves end in Error
    """Why an RT stream stopped before its last sample. The samples after it were never sent."""


class LinkLostError(StreamFault):
    """The RTC link to the controller failed mid-stream."""


class RtcSwitchOffError(StreamFault):
    """The controller's RTC switch dropped (hold, E-stop, error, or the program ended)."""

    def __init__(self, message: str, error_code: int = 0) -> None:
        super().__init__(message)
        self.error_code = error_code  # the controller's error code at the drop, 0 for none


class ControllerFaultError(StreamFault):
    """The controller reported an error code mid-stream."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


class StepLimitError(StreamFault):
    """A setpoint would move further in one cycle than the per-cycle limit allows."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index


class StreamStoppedError(StreamFault):
    """The stream was stopped on request (operator abort, daemon shutdown)."""

"""Exceptions evalkit raises below the CLI; the CLI turns each into a one-line message."""

from __future__ import annotations


class EvalkitError(Exception):
    """Base class: a user-facing problem with a message that says what to do."""


class UnknownNameError(EvalkitError, KeyError):
    """A backbone, suite, task, camera or protocol name that does not exist."""

    def __init__(self, kind: str, name: str, choices: list[str] | tuple[str, ...]):
        self.kind, self.name, self.choices = kind, name, list(choices)
        super().__init__(f"unknown {kind} '{name}'; choose one of: {', '.join(self.choices)}")

    def __str__(self) -> str:  # KeyError would add quotes
        return self.args[0]


class MissingExtraError(EvalkitError, ImportError):
    """A simulator package is not installed."""

    def __init__(self, suite: str, extra: str, cause: BaseException | None = None):
        detail = f" ({cause})" if cause else ""
        fix = f"pip install 'evalkit[{extra}]'" if extra else "install the package that provides the suite"
        super().__init__(f"suite '{suite}' needs its simulator{detail}: {fix}")


class GLBackendError(EvalkitError, RuntimeError):
    """No working OpenGL backend for headless rendering."""


class CheckpointError(EvalkitError, ValueError):
    """A weights file that is missing, unsafe, or does not match the architecture."""


class UsageError(EvalkitError, ValueError):
    """A command line that cannot start: a missing required key, a misplaced argument."""


class UnknownKeyError(UsageError, KeyError):
    """A configuration key that does not exist (a misspelling), with the closest valid key."""

    def __init__(self, key: str, suggestion: str | None = None, valid: list[str] | tuple[str, ...] = (),
                 detail: str | None = None):
        self.key, self.suggestion, self.valid = key, suggestion, list(valid)
        if suggestion:
            msg = f"unknown key '{key}' (did you mean '{suggestion}'?)"
        elif valid:
            msg = f"unknown key '{key}'; valid keys there: {', '.join(self.valid)}"
        else:
            msg = f"unknown key '{key}'"
        super().__init__(f"{msg}; {detail}" if detail else msg)

    def __str__(self) -> str:  # KeyError would add quotes
        return self.args[0]


class ValueRangeError(UsageError):
    """A configuration value of the wrong type or outside its valid range; names the key and the range."""

    def __init__(self, key: str, value: object, valid: str):
        self.key, self.value, self.valid = key, value, valid
        super().__init__(f"{key} must be {valid}, got {value!r}")


class NonFiniteError(EvalkitError, ValueError):
    """NaN or inf where a finite number is needed (an embedding, a loss, an action); the message names where."""

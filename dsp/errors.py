"""The DSP's one error root and its kinds; every message says what to do about it."""

from __future__ import annotations


class DSPError(ValueError):
    """Root of every error raised by :mod:`dsp`."""


class InvalidRecording(DSPError):
    """The record's content cannot be analysed (NaN, flat, too few samples, bad fs, ...)."""


class UnknownChannel(InvalidRecording):
    """A channel named or numbered by the user does not exist."""


class SignalTooShort(DSPError):
    """Too few revolutions of the reference shaft for a time-synchronous average."""


class MissingSpeedReference(DSPError):
    """No usable speed reference: no tacho pulses, no speed given, and none found in the vibration."""

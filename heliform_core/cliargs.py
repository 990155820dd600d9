"""argparse types shared by the command lines: a bad value is refused by name, before anything starts."""

from __future__ import annotations

import argparse
import math


def _number(text: str, unit: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of {unit}, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number of {unit}, got {text!r}")
    return value


def positive_s(text: str) -> float:
    """An argparse type: a positive, finite number of seconds."""
    value = _number(text, "seconds")
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def non_negative_s(text: str) -> float:
    """An argparse type: a finite number of seconds, 0 or more."""
    value = _number(text, "seconds")
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be 0 or more seconds, got {text!r}")
    return value


def positive_hz(text: str) -> float:
    """An argparse type: a positive, finite rate [Hz]."""
    value = _number(text, "Hz")
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive rate in Hz, got {text!r}")
    return value


def _whole(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def port_number(text: str) -> int:
    """An argparse type: a UDP or TCP port number, 0 (OS-assigned) to 65535."""
    value = _whole(text, "a port number")
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0..65535, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: a whole number of at least 1."""
    value = _whole(text, "a whole number")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def sysid(text: str) -> int:
    """An argparse type: a MAVLink system id of a vehicle, 1..254 (0 is broadcast, 255 a ground station)."""
    value = _whole(text, "a system id")
    if not 1 <= value <= 254:
        raise argparse.ArgumentTypeError(f"must be a system id 1..254, got {value}")
    return value


def speed(text: str) -> float:
    """An argparse type: a speed factor, simulated seconds per wall second
    (:func:`heliform_core.simtime.check_speed`'s range)."""
    from .simtime import SpeedError, check_speed

    try:
        return check_speed(text, "speed")
    except SpeedError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def speed_or_auto(text: str) -> float | str:
    """An argparse type: a :func:`speed`, or ``auto`` (the caller picks one)."""
    return "auto" if text == "auto" else speed(text)

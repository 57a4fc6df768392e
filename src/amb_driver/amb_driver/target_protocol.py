"""The datagram protocol between the driver and a real-time I/O target (an FPGA card sampling and
actuating the rig at 10 kHz), version 1. ``docs/target_protocol.md`` is its specification, with the
contract the target side keeps; this module is its one implementation on the host side (and in the
reference target, ``amb_driver.reference_target``).

Two datagrams, each one UDP payload, little-endian, fixed size, ending in a CRC-32 (zlib's, the
IEEE 802.3 polynomial) of every byte before it:

- **sample** (target to host, one per sample): the sample index, the target's clock, the four
  feedback probes, the two tip probes, the encoder's angle and count, the spin speed, the housing
  accelerometer, the load cell, the amplifier status and the target's own counters of what it
  received;
- **command** (host to target, one per sample answered): the sample it answers, a sequence
  number, the four control currents and the spin drive's setpoint and ramp.

Both start with a magic (``AMBS``, ``AMBC``), the version, flags and the target's session
number, which changes each time the target boots: how the host tells a restart from a reordering,
and how the target tells a command meant for its previous boot (a command echoes the session of
the sample it answers). ``decode_sample`` and ``decode_command`` classify what they refuse
(``DatagramError.kind``: ``truncated``, ``corrupted``, ``version``), so a driver can count each
class and go on. This module does not import rclpy or open sockets.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

#: The protocol version both sides speak; a datagram of another version is refused (``version``).
VERSION = 1

SAMPLE_MAGIC = b"AMBS"
COMMAND_MAGIC = b"AMBC"

# Header: magic, version, flags, session, sample index.
_HEADER = "<4sHHIQ"
# Sample: the target's tick period (ns of its clock), target time (ns), probes V13 W13 V24 W24 (m),
# tip V W (m), encoder angle (rad) and count, spin (Hz), housing acceleration V W (m/s^2), load
# cell V W (N), amplifier status, the target's counters (commands applied, late, invalid; samples
# spent in bias only). Every double is at an offset that is a multiple of 8.
_SAMPLE = _HEADER + "IQ4d2ddqd2d2dIIIII"
# Command: sequence, currents V13 W13 V24 W24 (A), spin setpoint (Hz) and ramp (Hz/s).
_COMMAND = _HEADER + "I4ddd"
_CRC = "<I"

SAMPLE_SIZE = struct.calcsize(_SAMPLE) + struct.calcsize(_CRC)
COMMAND_SIZE = struct.calcsize(_COMMAND) + struct.calcsize(_CRC)

# Amplifier status bits (the sample's ``status``).
STATUS_BIAS_ONLY = 1 << 0        # the target applies bias current only (no valid command in time)
STATUS_TOUCHDOWN = 1 << 1        # the rotor has touched a backup bearing (latched)
STATUS_AMPLIFIER_FAULT = 0xF << 8  # one bit per axis (V13, W13, V24, W24): its amplifier reports a fault

# Command flags.
COMMAND_SPIN = 1 << 0            # the spin fields are a setpoint to follow (else the drive is left alone)


class DatagramError(ValueError):
    """A datagram that is refused: ``kind`` names the class (``truncated``, ``corrupted``,
    ``version``), the message says what was found."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class SampleDatagram:
    """One sample as the target sends it (fields in SI units, axis order V13, W13, V24, W24)."""

    session: int
    sample: int
    target_time_ns: int
    probes: tuple[float, float, float, float]
    tip: tuple[float, float]
    encoder_angle: float
    encoder_count: int
    spin_hz: float
    housing_accel: tuple[float, float]
    load_cell: tuple[float, float]
    status: int = 0
    commands_applied: int = 0
    commands_late: int = 0
    commands_invalid: int = 0
    bias_only_samples: int = 0
    period_ns: int = 0
    flags: int = 0

    @property
    def bias_only(self) -> bool:
        return bool(self.status & STATUS_BIAS_ONLY)

    @property
    def touchdown(self) -> bool:
        return bool(self.status & STATUS_TOUCHDOWN)


@dataclass(frozen=True)
class CommandDatagram:
    """One command as the host sends it: the currents answering ``sample`` of the target's
    ``session`` (A), and the spin drive's setpoint and ramp when ``flags`` has ``COMMAND_SPIN``."""

    session: int
    sample: int
    sequence: int
    currents: tuple[float, float, float, float]
    spin_setpoint_hz: float = 0.0
    spin_ramp_hz_per_s: float = 0.0
    flags: int = 0


def _seal(body: bytes) -> bytes:
    return body + struct.pack(_CRC, zlib.crc32(body))


def _open(raw: bytes, size: int, magic: bytes, what: str) -> bytes:
    """The body of a datagram of ``size`` bytes after its checks, in the order a receiver makes them."""
    if len(raw) != size:
        raise DatagramError("truncated" if len(raw) < size else "corrupted",
                            f"a {what} datagram has {size} bytes, got {len(raw)}")
    body, (crc,) = raw[:-4], struct.unpack(_CRC, raw[-4:])
    if zlib.crc32(body) != crc:
        raise DatagramError("corrupted", f"the {what} datagram's CRC-32 does not match its bytes")
    found, version = raw[:4], struct.unpack_from("<H", raw, 4)[0]
    if found != magic:
        raise DatagramError("corrupted", f"a {what} datagram starts with {magic!r}, got {found!r}")
    if version != VERSION:
        raise DatagramError("version", f"protocol version {version}; this side speaks {VERSION}")
    return body


def encode_sample(d: SampleDatagram) -> bytes:
    return _seal(struct.pack(_SAMPLE, SAMPLE_MAGIC, VERSION, d.flags, d.session, d.sample, d.period_ns,
                             d.target_time_ns,
                             *d.probes, *d.tip, d.encoder_angle, d.encoder_count, d.spin_hz,
                             *d.housing_accel, *d.load_cell, d.status, d.commands_applied, d.commands_late,
                             d.commands_invalid, d.bias_only_samples))


def decode_sample(raw: bytes) -> SampleDatagram:
    """The sample in ``raw``; a ``DatagramError`` naming its class when it is refused."""
    v = struct.unpack(_SAMPLE, _open(raw, SAMPLE_SIZE, SAMPLE_MAGIC, "sample"))
    return SampleDatagram(session=v[3], sample=v[4], period_ns=v[5], target_time_ns=v[6], probes=v[7:11],
                          tip=v[11:13], encoder_angle=v[13], encoder_count=v[14], spin_hz=v[15],
                          housing_accel=v[16:18], load_cell=v[18:20], status=v[20], commands_applied=v[21],
                          commands_late=v[22], commands_invalid=v[23], bias_only_samples=v[24], flags=v[2])


def encode_command(d: CommandDatagram) -> bytes:
    return _seal(struct.pack(_COMMAND, COMMAND_MAGIC, VERSION, d.flags, d.session, d.sample, d.sequence,
                             *d.currents, d.spin_setpoint_hz, d.spin_ramp_hz_per_s))


def decode_command(raw: bytes) -> CommandDatagram:
    """The command in ``raw``; a ``DatagramError`` naming its class when it is refused. A command
    with a current or a setpoint that is not finite is refused too (``corrupted``: no host sends one)."""
    v = struct.unpack(_COMMAND, _open(raw, COMMAND_SIZE, COMMAND_MAGIC, "command"))
    currents = v[6:10]
    if not all(math.isfinite(c) for c in currents + v[10:11]) or math.isnan(v[11]):
        raise DatagramError("corrupted", f"a command with non-finite values {list(v[6:12])} "
                                         "(the ramp alone may be inf: a step)")
    return CommandDatagram(session=v[3], sample=v[4], sequence=v[5], currents=currents,
                           spin_setpoint_hz=v[10], spin_ramp_hz_per_s=v[11], flags=v[2])

"""The FPGA generators' serial protocol ("V2", with acknowledgements and an external trigger).

Frames host -> board are ``[code][data][crc]``, the CRC-8/SMBUS (polynomial 0x07, initial 0,
no reflection, no final XOR) of code and data. Phase and duty frames carry 64 unsigned 9-bit
values, channel 0 first, most significant bit first, packed into 72 bytes. Each frame is
answered with one byte: high nibble 0xF for a good CRC (0x0 for a bad one), low nibble the
meaning. See ``rig-protocols.md`` of the design material, section 1.
"""

from __future__ import annotations

from typing import Sequence

from ..errors import InputError

__all__ = [
    "SET_PHASES", "SET_DUTIES", "PLL", "INQUIRE", "SYNC", "DATA_LENGTH", "CHANNELS",
    "R_PHASES", "R_DUTIES", "R_PLL", "R_MASTER", "R_SLAVE", "R_SYNC_DONE", "R_SYNC_IGNORED", "R_INVALID",
    "crc8", "pack9", "unpack9", "frame", "reply_ok", "reply_kind", "resync_byte",
]

SET_PHASES, SET_DUTIES, PLL, INQUIRE, SYNC = 0x01, 0x02, 0x04, 0x08, 0x10
#: Data bytes per command code.
DATA_LENGTH = {SET_PHASES: 72, SET_DUTIES: 72, PLL: 18, INQUIRE: 0, SYNC: 0}
#: Channels per board.
CHANNELS = 64
# low nibble of a reply
R_PHASES, R_DUTIES, R_PLL, R_MASTER, R_SLAVE, R_SYNC_DONE, R_SYNC_IGNORED, R_INVALID = 1, 2, 3, 4, 5, 6, 7, 8

_TABLE = []
for _b in range(256):
    _c = _b
    for _ in range(8):
        _c = ((_c << 1) ^ 0x07) & 0xFF if _c & 0x80 else (_c << 1) & 0xFF
    _TABLE.append(_c)


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS of ``data`` (check value of b"123456789" is 0xF4)."""
    c = 0
    for b in data:
        c = _TABLE[c ^ b]
    return c


def pack9(values: Sequence[int]) -> bytes:
    """64 values 0..511 as a 576-bit big-endian stream of 72 bytes."""
    if len(values) != CHANNELS:
        raise InputError(f"a board takes {CHANNELS} values, got {len(values)}")
    acc = 0
    for v in values:
        v = int(v)
        if not 0 <= v <= 511:
            raise InputError(f"9-bit value out of range: {v}")
        acc = (acc << 9) | v
    return acc.to_bytes(72, "big")


def unpack9(data: bytes) -> list[int]:
    """Inverse of :func:`pack9`."""
    if len(data) != 72:
        raise InputError(f"expected 72 bytes, got {len(data)}")
    acc = int.from_bytes(data, "big")
    return [(acc >> (9 * (CHANNELS - 1 - i))) & 0x1FF for i in range(CHANNELS)]


def frame(code: int, data: bytes = b"") -> bytes:
    """``[code][data][crc]`` with the length checked against the code."""
    if code not in DATA_LENGTH:
        raise InputError(f"unknown command code 0x{code:02x}")
    if len(data) != DATA_LENGTH[code]:
        raise InputError(f"command 0x{code:02x} takes {DATA_LENGTH[code]} data bytes, got {len(data)}")
    body = bytes([code]) + bytes(data)
    return body + bytes([crc8(body)])


def reply_ok(reply: int) -> bool:
    """True when the board saw a good CRC (high nibble 0xF)."""
    return (reply >> 4) == 0xF


def reply_kind(reply: int) -> int:
    """Low nibble of a reply: what the board did."""
    return reply & 0x0F


def resync_byte(sent: bytes | None = None) -> int:
    """The first byte to send to a board that may hold ``sent`` with one byte lost.

    A board that lost byte i of a frame takes the next byte it receives as the frame's last, its
    CRC. Resynchronising with a fixed byte would complete that frame with a good CRC once in 256
    times, and the board would apply a frame that was never sent. The byte returned is an
    invalid command code (so that a board at a frame boundary answers it at once) that matches
    the CRC of none of the frames ``sent`` becomes with one of its bytes after the code lost.
    """
    if not sent:
        return 0x00
    taken = {crc8(sent[:i] + sent[i + 1:]) for i in range(1, len(sent))}
    for b in range(256):
        if b not in DATA_LENGTH and b not in taken:
            return b
    raise InputError("no resynchronisation byte avoids every misaligned CRC")  # pragma: no cover - 256 > 75

"""The FPGA generators' serial protocol ("V2", with acknowledgements and an external trigger).

Frames host -> board are ``[code][data][crc]``, the CRC-8/SMBUS (polynomial 0x07, initial 0,
no reflection, no final XOR) of code and data. Phase and duty frames carry 64 unsigned 9-bit
values, channel 0 first, most significant bit first, packed into 72 bytes. Each frame is
answered with one byte: high nibble 0xF for a good CRC (0x0 for a bad one), low nibble the
meaning. See ``rig-protocols.md`` of the design material, section 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from ..errors import InputError

__all__ = [
    "SET_PHASES", "SET_DUTIES", "PLL", "INQUIRE", "SYNC", "DATA_LENGTH", "CHANNELS",
    "R_PHASES", "R_DUTIES", "R_PLL", "R_MASTER", "R_SLAVE", "R_SYNC_DONE", "R_SYNC_IGNORED", "R_INVALID",
    "crc8", "pack9", "unpack9", "frame", "reply_ok", "reply_kind", "answers_inquiry", "resync_byte", "resync_burst",
    "FILLERS",
    "parser_states", "Hypotheses", "BOUNDARY", "ParserState",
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


def answers_inquiry(reply: int) -> bool:
    """True for a good reply to an inquiry: "I am master" or "I am slave"."""
    return reply_ok(reply) and reply_kind(reply) in (R_MASTER, R_SLAVE)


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


#: Bytes a resynchronisation may send: invalid codes at least two bit flips away from every
#: command code (every code has one bit set, so these have three or more), so that a board at a
#: frame boundary answers each at once even when one of its bits is flipped on the line.
FILLERS = tuple(b for b in range(256) if bin(b).count("1") >= 3)


#: A board's parser: None at a frame boundary, else (CRC so far, bytes still needed, the CRC
#: byte included).
ParserState = tuple[int, int] | None


def _step(state: ParserState, b: int) -> ParserState:
    """A board's parser after byte ``b``."""
    if state is None:
        return (_TABLE[b], DATA_LENGTH[b] + 1) if b in DATA_LENGTH else None
    crc, need = state
    return None if need == 1 else (_TABLE[crc ^ b], need - 1)


def _advance(intact: ParserState, one_lost: set[ParserState], b: int) -> tuple[ParserState, set[ParserState]]:
    """The hypotheses (see :class:`Hypotheses`) after byte ``b``."""
    lost = {_step(s, b) for s in one_lost}
    lost.add(intact)  # b itself lost: the parser stays where it was
    return _step(intact, b), lost


@dataclass(frozen=True)
class Hypotheses:
    """Where a board's parser may be, from a point where it was known: ``intact`` if no byte
    was lost since, ``one_lost`` the states it may be in if exactly one was (a lost code byte,
    or one made invalid by a flipped bit, parses the bytes after it as codes).

    Both are followed byte by byte from that point (:meth:`after`), so any number of bytes can
    be folded in without keeping them: the states do not depend on where a window of bytes
    begins, only on the frame boundary the first of them was received at.
    """

    intact: ParserState = None
    one_lost: frozenset[ParserState] = frozenset()

    def after(self, data: bytes) -> Hypotheses:
        """The hypotheses once the board has received ``data`` too.

        Parameters
        ----------
        data : bytes
            Bytes sent to the board after those already followed.

        Returns
        -------
        Hypotheses
            Its parser with none or one byte lost over everything since the known point
            (``data`` included).
        """
        a, lost = self.intact, set(self.one_lost)
        for b in data:
            a, lost = _advance(a, lost, b)
        return Hypotheses(a, frozenset(lost))

    def states(self) -> set[tuple[int, int]]:
        """The mid-frame states among the hypotheses (a boundary adds nothing)."""
        return {s for s in (self.intact, *self.one_lost) if s is not None}


#: no byte since a known frame boundary
BOUNDARY = Hypotheses()


def parser_states(sent: bytes, start: Hypotheses = BOUNDARY) -> set[tuple[int, int]]:
    """Where a board's parser may be after receiving ``sent`` from ``start`` (by default a frame
    boundary), with none or one of its bytes lost on the way (a lost code byte, or one made
    invalid, parses the rest as codes): the set of mid-frame states (CRC so far, bytes still
    needed); a hypothesis that ends at a frame boundary adds nothing."""
    return start.after(sent).states()


def resync_burst(sent: bytes = b"", length: int = 80, start: Hypotheses = BOUNDARY) -> bytes:
    """The bytes that bring a board that received ``sent`` from ``start`` (by default a frame
    boundary) back to one, in one write, without letting it apply a frame that was not sent.

    Every byte is one of :data:`FILLERS`, so a board at a boundary answers each with an
    invalid-code reply and stays there. A board left inside a frame (a lost byte, a code byte
    lost or corrupted, so that a data byte started a frame) completes it within the burst: the
    states it may be in are followed from the known boundary over *all* of ``sent`` and then
    over the burst itself, one byte lost anywhere in them (the burst's bytes included), and
    every byte is chosen to differ from the CRC of each state it would complete, so that frame
    fails. ``length`` (80) exceeds the longest frame (74) by more than one lost byte.

    The states must be followed from a boundary: the same bytes parsed from any other point
    (a window that begins inside a frame) give other states, and a byte chosen against those
    may be the CRC a state actually held expects.

    Parameters
    ----------
    sent : bytes
        The bytes sent to the board after ``start``.
    length : int
        Bytes in the burst.
    start : Hypotheses
        Where its parser may have been before ``sent``: :data:`BOUNDARY`, or older bytes
        folded in with :meth:`Hypotheses.after`.

    Returns
    -------
    bytes
        ``length`` bytes of :data:`FILLERS`.

    Raises
    ------
    InputError
        If at some byte every filler would complete a frame a board may hold with a good CRC
        (more than 160 such states at once).
    """
    h = start.after(sent)
    a, lost = h.intact, set(h.one_lost)
    out = bytearray()
    while len(out) < length:
        if a is None and lost <= {None}:  # every hypothesis at a boundary: a filler keeps it there
            out.extend(bytes([FILLERS[0]]) * (length - len(out)))
            break
        forbidden = {s[0] for s in (a, *lost) if s is not None and s[1] == 1}
        b = next((x for x in FILLERS if x not in forbidden), None)
        if b is None:
            raise InputError("no resynchronisation byte fails every frame a board may complete")
        out.append(b)
        a, lost = _advance(a, lost, b)
    return bytes(out)

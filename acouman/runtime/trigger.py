"""The boards' shared TRIGGER line: none (standalone boards), a Raspberry Pi GPIO through
libgpiod, or the line of emulated boards in another process (a Unix socket)."""

from __future__ import annotations

import time
from typing import Callable

from ..errors import ConfigError

__all__ = ["GpiodTrigger", "UnixSocketTrigger", "make_trigger"]


class GpiodTrigger:
    """The shared TRIGGER line on a Raspberry Pi GPIO, through libgpiod (the ``gpiod`` package):
    a low pulse of ``pulse`` seconds (the boards' G15 pin is pulled up)."""

    def __init__(self, chip: str, line: int, pulse: float = 5e-6) -> None:
        try:
            import gpiod  # noqa: F401
        except ImportError:
            raise ConfigError("trigger 'gpiod' needs the gpiod package (pip install gpiod) and a GPIO chip") from None
        import gpiod
        from gpiod.line import Direction, Value

        self._value = Value
        try:
            self._request = gpiod.request_lines(
                chip, consumer="acouman-trigger",
                config={line: gpiod.LineSettings(direction=Direction.OUTPUT, output_value=Value.ACTIVE)})
        except OSError as exc:
            raise ConfigError(f"cannot claim GPIO line {line} on {chip}: {exc}") from None
        self.line, self.pulse = line, pulse

    def __call__(self) -> None:
        self._request.set_value(self.line, self._value.INACTIVE)
        time.sleep(self.pulse)
        self._request.set_value(self.line, self._value.ACTIVE)


class UnixSocketTrigger:
    """The TRIGGER line of emulated boards in another process (``acouman emulate-generators
    --trigger-socket PATH``): a pulse is one byte sent, and it is over when the boards' process
    answers that every board applied (within ``timeout`` seconds)."""

    def __init__(self, path: str, timeout: float = 1.0) -> None:
        import socket

        from ..errors import GeneratorError

        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        try:
            self._sock.connect(path)
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"trigger unix:{path}: cannot connect: {exc.strerror or exc}") from None
        self._error = GeneratorError

    def __call__(self) -> None:
        try:
            self._sock.sendall(b"T")
            if self._sock.recv(1) != b"\x01":
                raise OSError("the boards' process closed the line")
        except OSError as exc:
            raise self._error(f"trigger unix:{self.path}: {exc}") from None

    def close(self) -> None:
        self._sock.close()


def make_trigger(spec: str) -> Callable[[], None] | None:
    """``none`` (standalone boards), ``gpiod:/dev/gpiochip0:17`` or ``unix:PATH`` (emulated
    boards in another process)."""
    if spec == "none":
        return None
    if spec.startswith("unix:") and len(spec) > 5:
        return UnixSocketTrigger(spec[5:])
    if spec.startswith("gpiod:"):
        try:
            _, chip, line = spec.split(":")
            return GpiodTrigger(chip, int(line))
        except ValueError:
            raise ConfigError(f"trigger {spec!r}: expected gpiod:CHIP:LINE, e.g. gpiod:/dev/gpiochip0:17") from None
    raise ConfigError(f"trigger {spec!r}: use 'none', gpiod:CHIP:LINE or unix:PATH")

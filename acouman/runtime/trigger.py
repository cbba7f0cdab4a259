"""The boards' shared TRIGGER line: none (standalone boards) or a Raspberry Pi GPIO through libgpiod."""

from __future__ import annotations

import time
from typing import Callable

from ..errors import ConfigError

__all__ = ["GpiodTrigger", "make_trigger"]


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


def make_trigger(spec: str) -> Callable[[], None] | None:
    """``none`` (standalone boards) or ``gpiod:/dev/gpiochip0:17``."""
    if spec == "none":
        return None
    if spec.startswith("gpiod:"):
        try:
            _, chip, line = spec.split(":")
            return GpiodTrigger(chip, int(line))
        except ValueError:
            raise ConfigError(f"trigger {spec!r}: expected gpiod:CHIP:LINE, e.g. gpiod:/dev/gpiochip0:17") from None
    raise ConfigError(f"trigger {spec!r}: use 'none' or gpiod:CHIP:LINE")

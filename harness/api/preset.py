"""What a plug-in package needs to add a table of its own to ``harness sweep`` and ``harness report``:
register a :class:`Preset` subclass with ``@PRESETS.register(name)``, as a method or a suite is."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PresetRow:
    """One row of a preset's table: the cell kind it runs on every chosen suite and seed."""

    method: str
    backbone: str = "openvla"
    peft: str = "full"
    label: str = ""  # the row's name in reports; empty: the built-in presets' name for it (supervised: the backbone)
    sets: tuple[tuple[str, str], ...] = ()  # the row's own --set values, e.g. (("method.tau_r", "0.1"),)


class Preset:
    """A plug-in's table: ``rows()`` x suites x seeds, with a caption; a column per suite. The
    sweep's selection flags narrow it as they narrow a built-in preset, and a method, backbone or
    suite it lacks joins it the same way."""

    caption: str = ""
    default_suites: tuple[str, ...] = ("dmc-reacher",)

    def rows(self) -> list[PresetRow]:
        raise NotImplementedError

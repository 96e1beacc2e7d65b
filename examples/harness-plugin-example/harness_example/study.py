"""A preset of the plug-in's own: its table for `harness sweep` and `harness report`."""

from harness.api import PRESETS, Preset, PresetRow


@PRESETS.register("dots-study")
class DotsStudy(Preset):
    """Dots study: top-k pseudo-labels against supervised adaptation on the dots suite (10% labels)."""

    caption = "Top-k pseudo-labels against supervised adaptation on dots (10% labels)"
    default_suites = ("dots",)

    def rows(self) -> list[PresetRow]:
        return [
            PresetRow("supervised", label="openvla-FT"),
            PresetRow("topk-pseudo"),
            PresetRow("topk-pseudo", label="topk-pseudo, all kept", sets=(("method.keep_fraction", "1.0"),)),
        ]

"""Quality presets: the speed/accuracy trade in one name.

Each preset fixes the panorama resolution, the emitter's face budget, the
resolution of the light fit and the render settings (samples per pixel, path depth, render width). The benchmark
(``depthlight bench``) measures what each costs and how far it is from a
high-quality reference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from depthlight_usd.errors import InvalidParameterError


@dataclass(frozen=True)
class QualityPreset:
    name: str
    pano_width_px: int       # equirectangular panorama width; height is half
    mesh_faces: int          # emitter face budget (triangles)
    spp: int                 # samples per pixel of the lighting render
    max_depth: int           # path depth of the lighting render
    render_width_px: int     # render width; height follows the plate's aspect
    light_fit_width_px: int  # panorama width at which the light stage fits the light to the photo

    @property
    def pano_height_px(self) -> int:
        return self.pano_width_px // 2

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS = {
    "draft": QualityPreset("draft", 512, 20_000, 16, 3, 480, 128),
    "preview": QualityPreset("preview", 2048, 100_000, 256, 4, 960, 128),
    "final": QualityPreset("final", 2048, 400_000, 256, 6, 1920, 128),
}
DEFAULT_QUALITY = "preview"


def get_preset(name: str) -> QualityPreset:
    if name not in PRESETS:
        raise InvalidParameterError(f"unknown quality {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]

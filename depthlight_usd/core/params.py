"""The parameters of a shot: what the user asked for, as every stage reads it."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

from depthlight_usd.core import layout


@dataclass
class ObjectSpec:
    """A virtual object to insert: its file, where its base rests (metres,
    world frame), a uniform scale and a rotation about +Y in degrees;
    ``floating``: it rests on nothing (no catcher at its base; its shadow
    falls on the surface below, :mod:`depthlight_usd.stages.catcher`)."""

    path: str
    at_m: tuple = (0.0, 0.0, 2.0)
    scale: float = 1.0
    rotate_y_deg: float = 0.0
    name: str = ""
    floating: bool = False


@dataclass
class ShotParams:
    """Every parameter of a shot; stages read the subset they need.

    ``options`` holds per-stage method options, e.g.
    ``{"hdr": {"light_gain": 20.0}, "depth": {"ceiling_height_m": 2.7}}``.
    ``source`` is the shot-relative copy of the input, set by the camera stage.
    """

    input_path: str
    camera_height_m: float
    fov_deg: float = 90.0
    tilt_deg: float = 0.0
    input_kind: str = "auto"
    quality: str = "preview"
    objects: list = field(default_factory=list)
    methods: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    depth_file: str | None = None
    source: str = ""
    #: a plate sequence (empty for a still): ``pattern`` (absolute, ``####``), ``first``, ``last``,
    #: ``reference`` (the frame the still stages see, ``input_path``), ``track`` (absolute),
    #: ``step`` (every step-th frame fused into the panorama), ``fps`` (docs/sequences.md)
    sequence: dict = field(default_factory=dict)

    def method(self, stage: str) -> str | None:
        return self.methods.get(stage)

    def stage_options(self, stage: str) -> dict:
        return dict(self.options.get(stage, {}))

    @property
    def source_relpath(self) -> str:
        """The input's copy inside the shot."""
        return layout.source_relpath(self.input_path)

    @property
    def plate_relpath(self) -> str:
        """The plate inside the shot."""
        return layout.plate_relpath(self.input_kind, self.input_path)

    @property
    def frames(self) -> list:
        """The sequence's frame numbers (empty for a still)."""
        return list(range(self.sequence["first"], self.sequence["last"] + 1)) if self.sequence else []

    def to_json(self) -> str:
        data = asdict(self)
        if not data["sequence"]:
            del data["sequence"]  # a still's parameters (and so its records) are as before sequences existed
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ShotParams":
        data = json.loads(text)
        data["objects"] = [ObjectSpec(**{**o, "at_m": tuple(o["at_m"])}) for o in data.get("objects", [])]
        return cls(**data)

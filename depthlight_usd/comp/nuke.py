"""A Nuke script that rebuilds the composite from the plate and the AOVs.

``comp/comp.nk`` reads ``comp/plate.exr`` (the plate, ACEScg, at render
resolution) and ``render/aovs.exr``, both ``raw`` (no colour conversion:
the script works the same under any OCIO config, values stay ACEScg), and:

* ratio form: ``Shuffle`` ``shadow`` -> ``Merge2 multiply`` onto the plate
  (``output rgb``), then ``Shuffle`` ``objects`` -> ``Merge2 over``;
* ``--bleeding``: ``Shuffle`` ``catcher`` -> ``Merge2 plus`` instead of the
  multiply.

``over`` is ``A + B (1 - A.alpha)`` with premultiplied A: exactly
:func:`depthlight_usd.comp.composite.composite`. ``Write`` renders
``comp/comp_nuke.exr`` (32-bit float, raw), next to ours for comparison.

Node inputs follow the ``.nk`` stack: a node with ``inputs N`` takes the top
N stack entries, the top one as input 0 (B of a Merge2). File paths are
relative to the script through ``[file dirname [value root.name]]``, so the
shot folder can be moved.
"""

from __future__ import annotations

from pathlib import Path

SCRIPT_DIR = "[file dirname [value root.name]]"


def _node(kind: str, knobs: dict) -> str:
    lines = [f"{kind} {{"]
    for key, value in knobs.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        if any(c in text for c in ' "[') and not text.startswith('"'):
            text = '"' + text.replace('"', '\\"') + '"'
        lines.append(f" {key} {text}")
    lines.append("}")
    return "\n".join(lines)


def nuke_script(width: int, height: int, *, plate: str = "plate.exr", aovs: str = "../render/aovs.exr",
                output: str = "comp_nuke.exr", bleeding: bool = False, version: str = "",
                frames: tuple | None = None) -> str:
    """The ``.nk`` text; paths are relative to the script's folder.

    ``frames = (first, last)``: a plate sequence; the paths are then
    ``####`` patterns, the Root carries ``first_frame`` / ``last_frame``
    and each Read ``first`` / ``last`` (``origfirst`` / ``origlast``)."""
    frame_knobs = {}
    root_frames = {}
    if frames is not None:
        first, last = (int(f) for f in frames)
        frame_knobs = {"first": first, "last": last, "origfirst": first, "origlast": last}
        root_frames = {"first_frame": first, "last_frame": last}
    background = ("catcher", "plus") if bleeding else ("shadow", "multiply")
    formula = ("objects + (1 - objects.A) * (plate + catcher)" if bleeding
               else "objects + (1 - objects.A) * plate * shadow")
    parts = [
        f"#! nuke script written by depthlight-usd {version}".rstrip(),
        f"# DepthLight differential composite (ACEScg, raw reads): comp = {formula}",
        _node("Root", {"inputs": 0, **root_frames, "format": f"{width} {height} 0 0 {width} {height} 1 DepthLight"}),
        _node("Read", {"inputs": 0, "file": f"{SCRIPT_DIR}/{plate}", "format": f"{width} {height} 0 0 {width} {height} 1 DepthLight",
                       **frame_knobs, "raw": True, "name": "Read_plate"}),
        "set N_plate [stack 0]",
        _node("Read", {"inputs": 0, "file": f"{SCRIPT_DIR}/{aovs}", **frame_knobs, "raw": True, "name": "Read_aovs"}),
        "set N_aovs [stack 0]",
        _node("Shuffle", {"in": background[0], "alpha": "white" if not bleeding else "black",
                          "name": f"Shuffle_{background[0]}"}),
        "set N_background_aov [stack 0]",
        "push $N_background_aov",
        "push $N_plate",
        _node("Merge2", {"inputs": 2, "operation": background[1], "output": "rgb",
                         "name": f"Merge_{background[0]}"}),
        "set N_background [stack 0]",
        "push $N_aovs",
        _node("Shuffle", {"in": "objects", "name": "Shuffle_objects"}),
        "set N_objects [stack 0]",
        "push $N_objects",
        "push $N_background",
        _node("Merge2", {"inputs": 2, "operation": "over", "name": "Over_objects"}),
        _node("Write", {"file": f"{SCRIPT_DIR}/{output}", "file_type": "exr", "datatype": '"32 bit float"',
                        "channels": "rgb", "raw": True, "name": "Write_comp"}),
    ]
    return "\n".join(parts) + "\n"


def write_sequence_script(path, width: int, height: int, first: int, last: int, bleeding: bool = False) -> Path:
    """``comp/comp_sequence.nk``: the composite of a plate sequence's frames
    ``first .. last`` (``plate.####.exr``, ``../render/aovs.####.exr`` ->
    ``comp_nuke.####.exr``)."""
    return write_nuke_script(path, width, height, plate="plate.####.exr", aovs="../render/aovs.####.exr",
                             output="comp_nuke.####.exr", bleeding=bleeding, frames=(first, last))


def write_nuke_script(path, width: int, height: int, **kwargs) -> Path:
    from depthlight_usd.version import __version__

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(nuke_script(width, height, version=__version__, **kwargs))
    return path

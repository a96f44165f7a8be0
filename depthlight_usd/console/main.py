"""``depthlight``: the command-line entry point.

Every subcommand is ``main(argv) -> int``; a user's mistake prints one line
``depthlight: error: ...`` and returns 1, never a traceback. Work in progress
goes through the ``depthlight_usd`` logger to stdout (``--log-level``,
``--quiet``); the command's result (``wrote ...``, ``shot: ...``) is printed.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import traceback
from contextlib import contextmanager
from pathlib import Path

from depthlight_usd.core import stderr
from depthlight_usd.core.progress import live_bar_cleared

PROG = "depthlight"
#: the package's logger; the CLI shows its records on stdout as bare messages
LOGGER = logging.getLogger("depthlight_usd")
LOG_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
_UNSIGNED = r"(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
#: a value argparse would mistake for an option: a negative number, or a comma list starting with one
NEGATIVE_VALUE = re.compile(rf"-{_UNSIGNED}(?:,[-+]?{_UNSIGNED})*")

EPILOG = """examples:
  depthlight run samples/classroom.jpg --fov 90 --camera-height 1.2 \\
      --object samples/bunny.ply --at 0.4,0.76,2.2 --scale 1.5 --out shots/classroom
  depthlight run pano.hdr --input-kind pano-hdr --camera-height 1.6 --out shots/x
  depthlight render shots/classroom/shot.usda --quality preview
  depthlight comp shots/classroom/shot.usda
  depthlight package shots/classroom                          # -> shots/classroom/shot.usdz
  depthlight run samples/classroom.jpg ... --render --comp      # photo to composite in one go
  depthlight stage depth shots/classroom --method room-prior
  depthlight run photo.jpg --camera-height 1.5 --out shots/y --depth-model da2.onnx   # your ONNX model
  depthlight run photo.jpg --config studio.toml --out shots/y                       # a studio's choices
  depthlight render shots/classroom --light envmap            # the same panorama at infinity, to compare
  depthlight eval --suite scenes --out report/                # composites against ground truth
  depthlight methods
"""


def _usage_error(prog: str, message: str) -> str:
    """One line: ``depthlight: error: MESSAGE (see 'PROG --help')``."""
    return f"{PROG}: error: {' '.join(message.splitlines())} (see '{prog} --help')\n"


def join_negative_values(parser: argparse.ArgumentParser, args: list) -> list:
    """``--at -0.5,0,2`` as ``--at=-0.5,0,2``: argparse takes a token like
    ``-0.5,0,2`` or ``-1e-3`` for an unknown option, not for the value.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        Its options that take a value (``nargs`` other than 0) are joined.
    args : list of str
        The command line, without the program name.

    Returns
    -------
    list of str
        ``args`` with each such option and a following :data:`NEGATIVE_VALUE`
        (``-5``, ``-1e-3``, ``-0.5,0,2``) as one ``OPTION=VALUE`` token;
        nothing after ``--`` changes.
    """
    takes_value = {s for action in parser._actions if action.nargs != 0 for s in action.option_strings}
    joined, index = [], 0
    while index < len(args):
        token = args[index]
        if token == "--":
            return joined + args[index:]
        if token in takes_value and index + 1 < len(args) and NEGATIVE_VALUE.fullmatch(args[index + 1]):
            joined.append(f"{token}={args[index + 1]}")
            index += 2
        else:
            joined.append(token)
            index += 1
    return joined


class _Parser(argparse.ArgumentParser):
    """The CLI's rules on top of argparse: a usage mistake is one line
    ``depthlight: error: ... (see 'depthlight COMMAND --help')`` and exit status
    1 (no usage block), and an option's value may be a negative number
    (:func:`join_negative_values`). ``--help`` and ``--version`` are argparse's."""

    def error(self, message: str):
        self.exit(1, _usage_error(self.prog, message))

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(join_negative_values(self, args), namespace)

    def parse_args(self, args=None, namespace=None):
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:  # left over by a subcommand: point at that subcommand's help
            command = getattr(namespace, "command", None)
            prog = f"{self.prog} {command}" if command else self.prog
            self.exit(1, _usage_error(prog, f"unrecognized arguments: {' '.join(extras)}"))
        return namespace


def _triple(text: str):
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers x,y,z, got {text!r}")
    return values


def _option(text: str):
    """``stage.key=value`` with value parsed as JSON when it can be."""
    import json

    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise argparse.ArgumentTypeError(f"expected stage.option=value, got {text!r}")
    key, value = text.split("=", 1)
    stage, name = key.split(".", 1)
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return stage, name, parsed


class _ObjectAction(argparse.Action):
    """``--object`` starts a new object; ``--at/--scale/--rotate-y/--floating`` set the last one."""

    def __call__(self, parser, namespace, values, option_string=None):
        objects = getattr(namespace, "objects", None) or []
        if self.dest == "object":
            objects.append({"path": values})
        elif not objects:
            parser.error(f"{option_string} must follow an --object")
        else:
            objects[-1][self.dest] = self.const if self.nargs == 0 else values
        namespace.objects = objects


def _add_run_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "run", help="photo or panorama -> USD shot (every stage)",
        description="Build a shot folder from one photo (or a 360 LDR/HDR panorama): camera, panorama, "
                    "HDR, depth, emissive mesh, objects, shadow catchers, preview and shot.usda. "
                    "Works in a sibling folder under the shot's lock and swaps it into place in one step when "
                    "every stage succeeded (docs/failures.md).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", help="the photo (JPEG/PNG/TIFF), a 2:1 panorama (.hdr/.exr for HDR) or a plate "
                                 "sequence's frame pattern (plate.####.exr, with --frames and --camera)")
    p.add_argument("--out", required=True, help="shot folder to create (refused if it exists, unless --force)")
    p.add_argument("--config", help="a TOML file of defaults: [run] and a table per stage (docs/config.md); "
                                    "flags given here win")
    p.add_argument("--input-kind", choices=["auto", "photo", "pano-ldr", "pano-hdr"],
                   help="auto (default): .hdr/.exr are HDR panoramas, 2:1 images LDR panoramas, else a photo")
    p.add_argument("--fov", dest="fov_deg", type=float,
                   help="horizontal field of view of the photo in degrees, 0 < fov < 180 (default 90)")
    p.add_argument("--tilt", dest="tilt_deg", type=float,
                   help="camera pitch in degrees, positive looks up, -90 < tilt < 90 (default 0)")
    p.add_argument("--camera-height", dest="camera_height_m", type=float,
                   help="height of the lens above the floor in metres (gives the scene its scale; required "
                        "unless the config has it)")
    p.add_argument("--quality", choices=["draft", "preview", "final"],
                   help="panorama size / mesh budget / render samples preset (default preview)")
    p.add_argument("--object", dest="object", action=_ObjectAction, metavar="FILE",
                   help="a USD, PLY or OBJ object to insert (repeatable; --at/--scale/--rotate-y follow it)")
    p.add_argument("--at", dest="at_m", action=_ObjectAction, type=_triple, metavar="X,Y,Z",
                   help="where the object's base rests, metres, world frame (+Z forward, +Y up, +X left)")
    p.add_argument("--scale", dest="scale", action=_ObjectAction, type=float, help="uniform scale of the object")
    p.add_argument("--rotate-y", dest="rotate_y_deg", action=_ObjectAction, type=float, metavar="DEG",
                   help="rotation of the object about +Y in degrees")
    p.add_argument("--floating", dest="floating", action=_ObjectAction, nargs=0, const=True,
                   help="the object rests on nothing: no shadow catcher at its base; its shadow falls on the real "
                        "surface below it when that is within 10 bounding radii of its centre")
    p.add_argument("--panorama-method", help="panorama fill method (see 'depthlight methods')")
    p.add_argument("--hdr-method", help="LDR -> HDR method")
    p.add_argument("--depth-method", help="depth method")
    p.add_argument("--depth-file", help="depth EXR for --depth-method file (lat-long, metres)")
    p.add_argument("--light-method", help="light fit: fit (default for an estimated HDR: the light intensities are "
                                          "fitted so the reconstructed room re-renders the photo) or none")
    p.add_argument("--emitter-method", help="emitter mesh: uniform (default: a lat-long grid at the preset's face "
                                            "budget) or adaptive (a quadtree within a tenth of it)")
    p.add_argument("--emitter-representation", choices=["mesh", "hybrid"],
                   help="emitter: mesh (default: the whole panorama as the mesh) or hybrid (the far field as a "
                        "dome, the sun as a distant light, the near field as the mesh)")
    p.add_argument("--panorama-model", help="ONNX inpainting model for --panorama-method onnx (docs/models.md)")
    p.add_argument("--panorama-command", metavar="'PROGRAM ARGS'",
                   help="outpainter for --panorama-method command, with {input} {mask} {output} {fov} "
                        "placeholders; split like a shell would, run without one")
    p.add_argument("--hdr-model", help="ONNX LDR->HDR model for --hdr-method onnx")
    p.add_argument("--hdr-input-encoding", choices=["srgb", "linear"],
                   help="what the HDR model takes (default: its metadata, else srgb)")
    p.add_argument("--depth-model", help="ONNX depth model for --depth-method onnx (Depth Anything V2 contract)")
    p.add_argument("--light-gain", type=float, help="hdr: peak gain of a clipped light of 0.01 sr (default 20)")
    p.add_argument("--ceiling-height", type=float,
                   help="depth: ceiling height above the floor in metres, above --camera-height "
                        "(default: from the wall/ceiling line in the photo, else 2.7)")
    p.add_argument("--set", dest="options", action="append", type=_option, default=[], metavar="STAGE.KEY=VALUE",
                   help="any method option, e.g. --set emitter.dome=true --set depth.wall_distance_m=4")
    p.add_argument("--force", action="store_true", help="update an existing shot folder (unchanged stages skip)")
    _add_sequence_flags(p)
    _add_safety_flags(p)
    p.add_argument("--render", action="store_true", help="also render the AOVs with Mitsuba (render/aovs.exr)")
    p.add_argument("--comp", action="store_true", help="also composite into the plate (comp/; needs --render)")
    p.add_argument("--package", action="store_true", help="also write the shot as one shot.usdz (layers, assets, "
                                                         "textures; see 'depthlight package')")
    _add_render_flags(p)
    p.add_argument("--bleeding", action="store_true", help="comp: additive form with the catcher term")
    return p


def _add_sequence_flags(p) -> None:
    """A plate sequence's flags (docs/sequences.md)."""
    p.add_argument("--frames", help="a plate sequence's frame range FIRST-LAST, e.g. 1001-1096 (the input is then "
                                    "a pattern, plate.####.exr)")
    p.add_argument("--camera", dest="camera_track", metavar="TRACK",
                   help="the sequence's camera track: a USD camera with time samples, a Nuke .chan or a CSV "
                        "(docs/sequences.md)")
    p.add_argument("--frame-step", dest="frame_step", type=int, default=1, metavar="N",
                   help="fuse every N-th frame into the panorama (default 1: every frame)")
    p.add_argument("--fps", type=float, default=24.0, help="the sequence's frames per second (default 24)")
    p.add_argument("--reference-frame", dest="reference_frame", type=int, metavar="FRAME",
                   help="the frame the light fit sees and the world is anchored at (default the first)")


def _add_safety_flags(p) -> None:
    """``--no-wait`` and ``--force-overwrite``, for every command that writes a shot."""
    p.add_argument("--no-wait", dest="no_wait", action="store_true",
                   help="fail at once when another depthlight is writing this shot (default: wait for it)")
    p.add_argument("--force-overwrite", dest="force_overwrite", action="store_true",
                   help="replace files edited by hand since their stage wrote them (default: keep them and stop; "
                        "see 'depthlight status')")


def _add_render_flags(p, quality: bool = False):
    if quality:
        p.add_argument("--quality", choices=["draft", "preview", "final"],
                       help="render with this preset's spp / path depth / width (default: the shot's)")
    p.add_argument("--spp", type=int, help="samples per pixel (default: the preset's)")
    p.add_argument("--max-depth", dest="max_depth", type=int, help="path depth (default: the preset's)")
    p.add_argument("--width", dest="width_px", type=int, help="render width in pixels; height follows the plate")
    p.add_argument("--variant", choices=["llvm_ad_rgb", "scalar_rgb"],
                   help="Mitsuba variant (default: llvm_ad_rgb when an LLVM >= 17 works, else scalar_rgb)")
    p.add_argument("--sampling", choices=["objects", "texture", "uniform"],
                   help="light sampling: by radiance x solid angle seen from the objects (default), by texture "
                        "radiance per texel, or uniformly by area (the baseline)")
    p.add_argument("--light", choices=["mesh", "mesh-only", "envmap"],
                   help="the room's light as the emissive mesh with the same panorama at infinity behind its holes "
                        "(default), the mesh alone (mesh-only: holes are black, the paper's form) or the panorama "
                        "infinitely far (envmap: the regular HDRI approach, for comparison)")
    p.add_argument("--sampler", choices=["multijitter", "independent"],
                   help="pixel sampler: correlated multi-jittered (default) or independent")
    p.add_argument("--seed", type=int, help="sampler seed (default 0)")
    p.add_argument("--full-frame", action="store_true",
                   help="render every pixel, not only the window where objects and catchers are")


def _render_options(args) -> dict:
    keys = ("quality", "spp", "max_depth", "width_px", "variant", "sampling", "sampler", "light", "seed")
    options = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    if getattr(args, "full_frame", False):
        options["crop"] = False
    return options


#: flags that set a stage option: (attribute, stage, option key, is a path)
MODEL_FLAGS = (("panorama_model", "panorama", "model", True), ("panorama_command", "panorama", "command", False),
               ("hdr_model", "hdr", "model", True), ("hdr_input_encoding", "hdr", "input_encoding", False),
               ("depth_model", "depth", "model", True))


def _collect_options(args) -> dict:
    options: dict = {}
    for stage, key, value in args.options:
        options.setdefault(stage, {})[key] = value
    for attribute, stage, key, is_path in MODEL_FLAGS:
        value = getattr(args, attribute, None)
        if value is not None:
            options.setdefault(stage, {})[key] = str(Path(value).expanduser().resolve()) if is_path else value
    if getattr(args, "emitter_representation", None):
        options.setdefault("emitter", {})["representation"] = args.emitter_representation
    if getattr(args, "light_gain", None) is not None:
        options.setdefault("hdr", {})["light_gain"] = args.light_gain
    if getattr(args, "ceiling_height", None) is not None:
        options.setdefault("depth", {})["ceiling_height_m"] = args.ceiling_height
    if getattr(args, "render", False):
        options.setdefault("render", {}).update(_render_options(args))
    if getattr(args, "bleeding", False):
        options.setdefault("comp", {})["bleeding"] = True
    return options


def _cmd_run(args) -> int:
    from depthlight_usd.errors import InvalidParameterError
    from depthlight_usd.pipeline import ObjectSpec, run_shot

    if not args.render:
        given = [k for k in _render_options(args) if k != "quality"]  # --quality is the run's own
        if given:
            flags = ", ".join("--" + {"width_px": "width", "crop": "full-frame"}.get(k, k).replace("_", "-")
                              for k in given)
            raise InvalidParameterError(f"{flags} only appl{'ies' if len(given) == 1 else 'y'} with --render: add --render, or render later with "
                                        f"'depthlight render SHOT {flags.split(', ')[0]} ...'")

    methods = {k: v for k, v in (("panorama", args.panorama_method), ("hdr", args.hdr_method),
                                  ("depth", args.depth_method), ("light", args.light_method),
                                  ("emitter", args.emitter_method)) if v}
    if args.depth_file and "depth" not in methods:
        methods["depth"] = "file"
    for stage, flag in (("panorama", "panorama_model"), ("hdr", "hdr_model"), ("depth", "depth_model")):
        if getattr(args, flag) and stage not in methods:
            methods[stage] = "onnx"  # a model given means its method
    if args.panorama_command and "panorama" not in methods:
        methods["panorama"] = "command"
    objects = []
    for o in getattr(args, "objects", None) or []:
        objects.append(ObjectSpec(path=o["path"], at_m=o.get("at_m", (0.0, 0.0, 2.0)), scale=o.get("scale", 1.0),
                                  rotate_y_deg=o.get("rotate_y_deg", 0.0), floating=o.get("floating", False)))
    result = run_shot(args.input, out=args.out, camera_height_m=args.camera_height_m, fov_deg=args.fov_deg,
                      tilt_deg=args.tilt_deg, input_kind=args.input_kind, quality=args.quality, objects=objects,
                      methods=methods, options=_collect_options(args), depth_file=args.depth_file,
                      config=args.config, force=args.force, render=args.render, comp=args.comp, log=LOGGER.info,
                      wait=not args.no_wait, force_overwrite=args.force_overwrite, frames=args.frames,
                      camera_track=args.camera_track, frame_step=args.frame_step, fps=args.fps,
                      reference_frame=args.reference_frame)
    if args.package:
        from depthlight_usd.usd.package import package_shot

        # run_shot refused an existing folder without --force, so this package is the run's own output
        package_shot(result["shot"], force=True)
    _print_written(Path(args.out))
    print(f"shot: {result['shot']}")
    return 0


def _print_written(shot_dir: Path) -> None:
    print(f"wrote {shot_dir}/:")
    for path in sorted(p for p in shot_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(shot_dir)
        if rel.parts[0] != ".depthlight":  # the manifest: bookkeeping, not a result
            print(f"  {rel}  ({path.stat().st_size / 1024:.0f} KiB)")


def _cmd_stage(args) -> int:
    from depthlight_usd.core.config import load_config
    from depthlight_usd.pipeline import run_stage

    options, method = {}, args.method
    if args.config:
        cfg = load_config(args.config)
        options.update(cfg.options.get(args.name, {}))
        method = method or cfg.methods.get(args.name)
    for stage, key, value in args.options:
        if stage != args.name:
            return _fail(f"--set {stage}.{key}: this command runs stage {args.name!r} only")
        options[key] = value
    if args.model:
        options["model"] = str(Path(args.model).expanduser().resolve())
        method = method or "onnx"
    result = run_stage(args.name, args.shot, method=method, options=options, log=LOGGER.info,
                       wait=not args.no_wait, force_overwrite=args.force_overwrite)
    if result["stale"]:
        print(f"out of date now: {', '.join(result['stale'])} "
              f"(run 'depthlight stage NAME {args.shot}' for each, in that order)")
    print(f"shot: {result['shot']}")
    return 0


def _shot_dir(text: str) -> Path:
    from depthlight_usd.core.files import absolute_path

    path = absolute_path(text)  # `comp ..` from inside the shot; a current folder a commit replaced: said
    return path.parent if path.suffix in (".usda", ".usd", ".usdc") else path


def _cmd_render(args) -> int:
    from depthlight_usd.pipeline import run_stage

    shot = _shot_dir(args.shot)
    if args.frames is not None:
        return _render_frames(args, shot)
    farm = [flag for flag, given in (("--scheduler", args.scheduler), ("--workers", args.workers),
                                     ("--chunk", args.chunk != CHUNK_FRAMES)) if given]
    if farm:
        return _fail(f"{', '.join(farm)} go{'es' if len(farm) == 1 else ''} with --frames (a plate sequence's frames "
                     f"on Dask); a still renders in this process")
    result = run_stage("render", shot, options=_render_options(args), force=args.force, log=LOGGER.info,
                       wait=not args.no_wait, force_overwrite=args.force_overwrite)
    _print_outputs(shot, ["render/aovs.exr", "render/objects.png", "render/shadow.png"])
    print(f"next: depthlight comp {result['shot']}")
    return 0


def _frame_range(text: str) -> tuple:
    from depthlight_usd.sequence.frames import parse_frame_range

    frame_range = parse_frame_range(text)
    return frame_range.first, frame_range.last


def _farm_client(args):
    """None (serial) or a Dask client of ``--scheduler`` / a LocalCluster of ``--workers``."""
    from depthlight_usd.errors import InvalidParameterError

    from depthlight_usd.farm.batch import dask_client

    if args.chunk < 1:
        raise InvalidParameterError(f"--chunk must be at least 1 frame per task, got {args.chunk}")
    if args.workers < 0:
        raise InvalidParameterError(f"--workers must be at least 1 for a local cluster, or 0 for this process, got "
                                    f"{args.workers}")
    if args.scheduler and not re.fullmatch(r"(tcp|tls|ws|wss)://[^\s/:]+:\d{1,5}/?", args.scheduler):
        raise InvalidParameterError(f"--scheduler must be a Dask scheduler address, tcp://HOST:PORT (e.g. "
                                    f"tcp://farm01:8786), got {args.scheduler!r}")
    if args.scheduler or args.workers:
        return dask_client(args.scheduler, args.workers or 2)
    return None


def _render_frames(args, shot: Path) -> int:
    """``depthlight render SHOT --frames [A-B]``: each frame's AOVs and composite."""
    from depthlight_usd.core import layout
    from depthlight_usd.farm.batch import render_sequence

    frames = None if args.frames == "all" else _frame_range(args.frames)
    comp = {"bleeding": True} if args.bleeding else {}
    client = _farm_client(args)
    try:
        result = render_sequence(shot, frames, render=_render_options(args), comp=comp, client=client,
                                 chunk=args.chunk, lock=not args.no_shot_lock, force=args.force, log=LOGGER.info)
    finally:
        if client is not None:
            client.close()
    print(f"rendered {result['frames_rendered']} frames in {result['seconds']:.1f} s: "
          f"{shot / layout.AOVS_FRAMES}, {shot / layout.COMP_FRAMES}, {shot / layout.NUKE_SEQUENCE}")
    return 0


#: ``--chunk``'s default (farm.batch.DEFAULT_CHUNK, not imported here: the parser stays light)
CHUNK_FRAMES = 4


def _add_farm_flags(p, batch: bool) -> None:
    """Where the frames run: serial here, a LocalCluster, or a studio's Dask scheduler."""
    p.add_argument("--scheduler", metavar="tcp://HOST:8786", help="a Dask scheduler to run the frames on")
    p.add_argument("--workers", type=int, default=2 if batch else 0,
                   help="worker processes of a local Dask cluster (" + ("default 2; " if batch else "default 0: ")
                        + "0 runs every task in this process)")
    p.add_argument("--chunk", type=int, default=CHUNK_FRAMES, help=f"frames per task (default {CHUNK_FRAMES})")


def _cmd_comp(args) -> int:
    from depthlight_usd.pipeline import run_stage

    shot = _shot_dir(args.shot)
    from depthlight_usd.core.files import require_regular_file

    require_regular_file(shot / "render" / "aovs.exr", "render AOVs")  # a FIFO there: said as one, not as missing
    if not (shot / "render" / "aovs.exr").is_file():
        return _fail(f"{shot} has no render/aovs.exr; run 'depthlight render {shot}' first")
    options = {} if args.bleeding is None else {"bleeding": bool(args.bleeding)}  # absent: the shot's recorded choice
    if args.view:
        options["view"] = args.view
    run_stage("comp", shot, options=options, force=args.force, log=LOGGER.info, wait=not args.no_wait,
              force_overwrite=args.force_overwrite)
    _print_outputs(shot, ["comp/comp.exr", "comp/comp.png", "comp/comp.nk", "comp/plate.exr"])
    return 0


def _print_outputs(shot_dir: Path, rels) -> None:
    print("wrote:")
    for rel in rels:
        path = shot_dir / rel
        if path.is_file():
            print(f"  {path}  ({path.stat().st_size / 1024:.0f} KiB)")


def _print_registry(registry, indent: str) -> None:
    """One line per method of a :class:`~depthlight_usd.core.registry.Registry`,
    the default marked."""
    for method in registry.methods():
        marked = method.name == registry.default and "(default)" not in method.description
        print(f"{indent}{method.name:<12} {method.description}{' (default)' if marked else ''}")


def _cmd_methods(args) -> int:
    from depthlight_usd.comp.stage import OPTIONS as COMP_OPTIONS
    from depthlight_usd.core.layout import ORDER, RENDER_ORDER
    from depthlight_usd.pipeline import STAGES
    from depthlight_usd.render.lights import METHODS as LIGHT_SAMPLING
    from depthlight_usd.render.mitsuba_scene import (
        LIGHT_REPRESENTATIONS,
        PIXEL_SAMPLERS,
    )

    def choices(names) -> str:  # the first is what the render stage uses unless told
        return ", ".join([f"{names[0]} (default)", *names[1:]])

    for name in ORDER + RENDER_ORDER:
        spec = STAGES[name]
        print(f"{name:<9} {spec.description}")
        if spec.methods is not None:
            _print_registry(spec.methods, "    ")
        if name == "render":
            print("    sampling (--sampling):")
            _print_registry(LIGHT_SAMPLING, "      ")
            print(f"    light (--light): {choices(LIGHT_REPRESENTATIONS)}")
            print(f"    sampler (--sampler): {choices(PIXEL_SAMPLERS)}")
        if name == "comp":
            print(f"    options: {', '.join(sorted(COMP_OPTIONS))} (--bleeding, --view)")
    return 0


def _cmd_bench(args) -> int:
    presets = args.preset or ["draft", "preview", "final"]
    for flag, value, lo, hi in (("--repeats", args.repeats, 1, 100), ("--width", args.width_px, 16, 16384),
                                ("--spp", args.spp, 1, 1_000_000)):
        if value is not None and not lo <= value <= hi:
            return _fail(f"{flag} must be {lo}..{hi}, got {value}")
    if args.render:
        from depthlight_usd.bench.render import bench_render

        bench_render(args.input, presets=presets, width_px=args.width_px, fov_deg=args.fov_deg,
                     camera_height_m=args.camera_height_m, plot=args.plot)
    if args.lights:
        from depthlight_usd.bench.render import bench_lights

        if not args.shot:
            return _fail("--lights needs --shot SHOT (a shot made by 'depthlight run')")
        bench_lights(_shot_dir(args.shot), spp=args.spp, width_px=args.width_px // 2)
    if args.onnx:
        from depthlight_usd.bench.models import bench_models

        bench_models(args.input, preset=(args.preset or ["preview"])[0], repeats=args.repeats, fov_deg=args.fov_deg)
    if args.sequence:
        from depthlight_usd.bench.sequence import bench_sequence

        bench_sequence(args.work, log=LOGGER.info)
    if args.adaptive:
        from depthlight_usd.bench.adaptive import DEFAULT_PRESETS, bench_adaptive

        bench_adaptive(args.bench_out, presets=args.preset or DEFAULT_PRESETS, settings={"repeats": args.repeats},
                       plot=str(Path(args.bench_out) / "error_vs_time.png"))
    if args.stages or not (args.render or args.lights or args.onnx or args.sequence
                               or args.adaptive):
        from depthlight_usd.bench.stages import bench_stages

        bench_stages(args.input, presets=presets, repeats=args.repeats, fov_deg=args.fov_deg,
                     camera_height_m=args.camera_height_m)
    return 0


def _cmd_eval(args) -> int:
    if args.config:  # a broken config is said before any case runs, not by the first case that reads it
        from depthlight_usd.core.config import load_config

        load_config(args.config)
    if args.suite != "hdr" and (args.calibrate or args.outdoor or args.tune_light_prior):
        return _fail("--calibrate, --tune-light-prior and --outdoor go with --suite hdr")
    if args.suite == "hdr":
        if args.config or args.seeds or args.scene or args.emitter:
            return _fail("--suite hdr takes --panorama, --size, --outdoor, --calibrate and --tune-light-prior (not "
                         "--config, --seeds, --emitter, --scene)")
        if args.calibrate and args.tune_light_prior:
            return _fail("--calibrate and --tune-light-prior are two runs: give one")
        from depthlight_usd.eval.hdr_suite import eval_calibrate, eval_hdr
        from depthlight_usd.eval.light_prior import tune_light_prior

        run = eval_calibrate if args.calibrate else tune_light_prior if args.tune_light_prior else eval_hdr
        run(args.out, size=args.size, panoramas=args.panorama, outdoor=args.outdoor, log=LOGGER.info)
        return 0
    if args.suite == "hdri":
        if args.emitter:
            return _fail("--emitter goes with --suite scenes (the hdri suite lights probes with the panorama alone)")
        if args.seeds or args.scene:
            return _fail("--seeds and --scene go with --suite scenes (the hdri suite crops panoramas: --panorama, "
                         "--size)")
        from depthlight_usd.eval.hdri import eval_hdri

        eval_hdri(args.out, size=args.size, panoramas=args.panorama, config=args.config, log=LOGGER.info)
        return 0
    from depthlight_usd.eval.suite import DEFAULT_EMITTER, eval_scenes

    try:
        seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else None
    except ValueError:
        return _fail(f"--seeds {args.seeds!r}: give whole numbers separated by commas, e.g. --seeds 1,2,3")
    if seeds is not None and (min(seeds) < 0 or len(set(seeds)) != len(seeds)):
        return _fail(f"--seeds {args.seeds!r}: give each room's seed once, 0 or more, e.g. --seeds 1,2,3")
    if args.scene and seeds is None:
        seeds = []  # only the scenes asked for
    eval_scenes(args.out, size=args.size, seeds=seeds, xml_scenes=args.scene or (), config=args.config,
                emitter=args.emitter or DEFAULT_EMITTER, log=LOGGER.info)
    return 0


def _add_stage_parser(sub) -> argparse.ArgumentParser:
    from depthlight_usd.core.layout import ORDER, RENDER_ORDER

    s = sub.add_parser("stage", help="re-run one stage of an existing shot",
                       description="Re-run one stage of a shot with its recorded parameters (and any override); "
                                   "shot.usda records the change. Later stages are listed if now out of date.")
    s.add_argument("name", choices=ORDER + RENDER_ORDER, help="the stage")
    s.add_argument("shot", help="the shot folder")
    s.add_argument("--method", help="switch the stage's method (see 'depthlight methods')")
    s.add_argument("--set", dest="options", action="append", type=_option, default=[], metavar="STAGE.KEY=VALUE",
                   help="a method option of this stage")
    s.add_argument("--model", help="ONNX model for the stage's onnx method (implies --method onnx)")
    s.add_argument("--config", help="take this stage's method and options from a TOML config ([NAME] table)")
    _add_safety_flags(s)
    return s


def _add_render_parser(sub) -> argparse.ArgumentParser:
    r = sub.add_parser("render", help="render the shot's AOVs with the Mitsuba delegate",
                       description="Render render/aovs.exr (objects, shadow, catcher, mask, depth; ACEScg) from the "
                                   "composed shot.usda with Mitsuba 3, plus previews. Re-rendering with the same "
                                   "options is skipped unless something changed.",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("shot", help="shot.usda or the shot folder")
    _add_render_flags(r, quality=True)
    r.add_argument("--force", action="store_true", help="render even when nothing changed (with --frames: every "
                                                        "frame asked for)")
    r.add_argument("--frames", nargs="?", const="all", metavar="A-B",
                   help="a plate sequence: render and composite these frames (default all) into "
                        "render/aovs.####.exr and comp/comp.####.exr, skipping frames already done")
    r.add_argument("--bleeding", action="store_true", help="--frames: composite in the additive form")
    r.add_argument("--no-shot-lock", dest="no_shot_lock", action="store_true",
                   help="--frames: do not hold the shot's lock (an OpenCue frame layer, ordered after the "
                        "estimation layer; its chunks write disjoint frames)")
    _add_farm_flags(r, batch=False)
    _add_safety_flags(r)
    return r


def _add_batch_parser(sub) -> argparse.ArgumentParser:
    b = sub.add_parser("batch", help="many shots and their frames as tasks on Dask (or an OpenCue job)",
                       description="Run a batch file's shots (TOML: [defaults], [render], [comp], one [[shot]] "
                                   "each; docs/sequences.md): the estimation stages once per shot, then the frames "
                                   "in chunks, on a local Dask cluster (--workers), a studio's scheduler "
                                   "(--scheduler) or serially (--workers 0). Resumable: stages and frames already "
                                   "done are skipped. --export-opencue writes the OpenCue job instead of running.")
    b.add_argument("batch_file", metavar="BATCH.toml", help="the batch file")
    _add_farm_flags(b, batch=True)
    b.add_argument("--export-opencue", dest="export_opencue", metavar="JOB.xml",
                   help="write the OpenCue job spec (one estimation layer and one frame-range layer per shot) "
                        "and run nothing")
    b.add_argument("--show", default="depthlight", help="--export-opencue: the show (default depthlight)")
    b.add_argument("--user", help="--export-opencue: the user (default $USER)")
    b.add_argument("--force", action="store_true", help="--export-opencue: replace an existing job file")
    return b


def _cmd_batch(args) -> int:
    from depthlight_usd.farm.batch import load_batch, run_batch

    batch = load_batch(args.batch_file)
    if args.export_opencue:
        from depthlight_usd.farm.opencue import write_job

        path = write_job(batch, args.export_opencue, force=args.force, show=args.show, user=args.user,
                         chunk=args.chunk)
        print(f"wrote {path} ({len(batch.jobs)} shots; submit it with cuecmd or CueGUI)")
        return 0
    client = _farm_client(args)
    try:
        result = run_batch(batch, client=client, chunk=args.chunk, log=LOGGER.info)
    finally:
        if client is not None:
            client.close()
    for name, shot in result["shots"].items():
        print(f"{name}: stages run: {', '.join(shot['ran']) or 'none'}; frames rendered: "
              f"{sum(r['rendered'] for r in shot['frames'])}")
    print(f"batch done in {result['seconds']:.1f} s ({result['frames_rendered']} frames rendered)")
    return 0


def _add_comp_parser(sub) -> argparse.ArgumentParser:
    c = sub.add_parser("comp", help="composite the AOVs into the plate (EXR, PNG, Nuke script)",
                       description="comp = objects + (1 - objects.A) * plate * shadow, written as comp/comp.exr "
                                   "(ACEScg), comp/comp.png (sRGB) and comp/comp.nk (the same graph in Nuke).")
    c.add_argument("shot", help="shot.usda or the shot folder")
    c.add_argument("--bleeding", action=argparse.BooleanOptionalAction, default=None,
                   help="additive form: objects + (1 - A) * (plate + catcher), with the objects' bounce light; "
                        "--no-bleeding: the ratio form (default: the shot's choice, else the ratio form)")
    c.add_argument("--view", help="OCIO view of 'sRGB - Display' for comp.png (default Un-tone-mapped)")
    c.add_argument("--force", action="store_true", help="composite even when nothing changed")
    _add_safety_flags(c)
    return c


def _add_package_parser(sub) -> argparse.ArgumentParser:
    k = sub.add_parser("package", help="write the shot as one .usdz file (every layer, asset and texture inside)",
                       description="Package shot.usda and everything it depends on (layers, the crate geometry, "
                                   "assets, EXR textures, the plate) into one uncompressed .usdz that opens in "
                                   "usdview, Houdini or Blender. Written under a temporary name, then renamed.")
    k.add_argument("shot", help="shot.usda or the shot folder")
    k.add_argument("--out", help="the .usdz to write (default SHOT/shot.usdz)")
    k.add_argument("--force", action="store_true", help="replace an existing package")
    return k


def _cmd_package(args) -> int:
    from depthlight_usd.usd.package import package_shot

    path = package_shot(args.shot, args.out, force=args.force)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


def _add_status_parser(sub) -> argparse.ArgumentParser:
    t = sub.add_parser("status", help="list a shot's stale, hand-edited and missing files",
                       description="For each stage: ok, stale (its inputs or parameters changed since it ran), "
                                   "edited (its output changed since it wrote it: kept by later runs unless "
                                   "--force-overwrite), missing, or not run. Reads only. Exit status 0 when every "
                                   "stage is ok or not run, 3 otherwise.")
    t.add_argument("shot", help="shot.usda or the shot folder")
    return t


#: ``depthlight status``'s exit status when something is stale, edited or missing
STATUS_NOT_CLEAN = 3


def _cmd_status(args) -> int:
    from depthlight_usd.pipeline import shot_status

    result = shot_status(_shot_dir(args.shot))
    print(f"shot: {result['shot']}")
    for row in result["stages"]:
        files = f": {', '.join(row['files'])}" if row["files"] else ""
        print(f"  {row['stage']:<9} {row['state']}{files}")
    clean = all(row["state"] in ("ok", "not run") for row in result["stages"])
    return 0 if clean else STATUS_NOT_CLEAN


def _add_methods_parser(sub) -> argparse.ArgumentParser:
    return sub.add_parser("methods", help="list every stage and its methods",
                          description="List every stage, what it does, and the methods it can use.")


def _add_bench_parser(sub) -> argparse.ArgumentParser:
    b = sub.add_parser("bench", help="time every stage for each quality preset",
                       description="Run the estimation stages on a photo for each preset and print seconds per "
                                   "stage (best of --repeats).")
    b.add_argument("--stages", action="store_true", help="per-stage timing table of the estimation (the default)")
    b.add_argument("--render", action="store_true",
                   help="photo -> composite per preset: seconds per stage, end to end, and composite RMSE against "
                        "the final preset at 4x spp (object pixels, shadow region), with a plot")
    b.add_argument("--lights", action="store_true",
                   help="light sampling methods at equal spp against a 4096 spp reference (needs --shot)")
    b.add_argument("--onnx", action="store_true",
                   help="seconds per stage of the ONNX path, with stand-in models of realistic size built here")
    b.add_argument("--sequence", action="store_true",
                   help="plate sequences: seen fraction and diffuse lighting error vs frames fused (1, 4, 12, 48) "
                        "on procedural rooms, and frames/minute of render + comp at draft, serial vs 2 Dask workers")
    b.add_argument("--work", default="bench/sequence", help="--sequence: the folder for its plates and shots")
    b.add_argument("--adaptive", action="store_true",
                   help="the uniform emitter mesh against the adaptive one with the hybrid representation (dome, "
                        "sun) per preset on the scenes suite's worlds, true panorama and depth: object / shadow RMSE, "
                        "render seconds at equal spp (480 px, median of --repeats renders), faces, layer bytes, "
                        "with a plot; draft and preview unless --preset says (about 20 min on 2 cores)")
    b.add_argument("--out", dest="bench_out", default="bench/adaptive",
                   help="--adaptive: folder for the worlds' shots and results.json (default bench/adaptive)")
    b.add_argument("--shot", help="shot for --lights")
    b.add_argument("--spp", type=int, default=16, help="--lights: samples per pixel compared (default 16)")
    b.add_argument("--width", dest="width_px", type=int, default=960, help="render width for --render (default 960)")
    b.add_argument("--plot", default="bench/error_vs_time.png", help="--render: where the PNG plot goes")
    b.add_argument("--input", default=str(Path(__file__).resolve().parents[2] / "samples" / "classroom.jpg"))
    b.add_argument("--preset", action="append", choices=["draft", "preview", "final"])
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--fov", dest="fov_deg", type=float, default=90.0)
    b.add_argument("--camera-height", dest="camera_height_m", type=float, default=1.2)
    return b


def _add_eval_parser(sub) -> argparse.ArgumentParser:
    e = sub.add_parser("eval", help="compare composites with ground truth (procedural rooms rendered in Mitsuba)",
                       description="Render procedural rooms (plate, true insertion), run the pipeline from the "
                                   "plate, and compare depthlight, hdri-infinite (the same panorama infinitely far) "
                                   "and mirror (Khan et al. 2006) composites with the truth; or (--suite hdri) light "
                                   "probe spheres from crops of real HDR panoramas; or (--suite hdr) the HDR and "
                                   "light stages on whole real panoramas exposed like a phone (energy and probe "
                                   "irradiance against the truth; --calibrate fits the itm gain law). Writes "
                                   "results.json, summary.md and contact sheets.")
    e.add_argument("--suite", default="scenes", choices=["scenes", "hdri", "hdr"],
                   help="scenes: procedural rooms with exact truth (default); hdri: crops of real HDR panoramas, "
                        "lighting compared on probe spheres; hdr: whole real panoramas as a phone records them, "
                        "the hdr stage (itm) and the light fit compared with the true energy")
    e.add_argument("--panorama", action="append", help="hdri/hdr: an HDR panorama (repeatable; default the CC0 "
                                                       "ones in ../shared/data/hdri)")
    e.add_argument("--out", required=True, help="report folder (results.json, summary.md, cases/)")
    e.add_argument("--size", default="small", choices=["small", "full"],
                   help="scenes small: 2 rooms at 160 px (about 5 min on 2 cores), full: 6 rooms at 480 px; hdri small: "
                        "3 headings at 75 degrees, full: 8 headings x 60/75/90 degrees; hdr small: 4 panoramas "
                        "(2 indoor, the outdoor ones) at 512 px, full: all at 1024 px")
    e.add_argument("--seeds", help="scenes: procedural room seeds, comma-separated (default: the size's)")
    e.add_argument("--config", help="also run the pipeline with this studio config (its ONNX models, its "
                                    "outpainter) as the method 'configured'; hdri reads its [panorama] and [hdr]")
    e.add_argument("--scene", action="append", help="scenes: a Mitsuba XML scene (file or folder, repeatable), "
                                                    "e.g. ../shared/data/scenes/cornell-box")
    e.add_argument("--emitter", choices=["hybrid", "uniform"],
                   help="scenes: what the depthlight shots model: hybrid (default: the adaptive near-field mesh, the "
                        "far field as a dome, a sun as a distant light) or uniform (the pipeline's default uniform "
                        "all-mesh grid)")
    e.add_argument("--outdoor", action="append", metavar="NAME",
                   help="hdr: file stems of outdoor panoramas (repeatable or comma-separated; default "
                        "kiara_1_dawn,venice_sunset); the others are indoor")
    e.add_argument("--calibrate", action="store_true",
                   help="hdr: fit the itm gain law (light_gain, size_exponent) to the panoramas' true clipped "
                        "energy, leave-one-out, into calibration.json and calibration.md (no pipeline run)")
    e.add_argument("--tune-light-prior", action="store_true",
                   help="hdr: choose the light fit's seen-light prior and effective samples on a grid by "
                        "leave-one-panorama-out (12 pipeline runs per panorama), into light_prior.json and "
                        "light_prior.md")
    return e


def _add_log_flags(parser: argparse.ArgumentParser, default) -> None:
    """``--log-level`` and ``--quiet``: one setting (the last given wins), on the
    root parser with its default and on each subcommand with ``argparse.SUPPRESS``
    (so a subcommand that is not given them keeps the root's)."""
    parser.add_argument("--log-level", dest="log_level", choices=list(LOG_LEVELS), default=default,
                        metavar="LEVEL", help=f"what to print while working: {', '.join(LOG_LEVELS)} (default info)")
    parser.add_argument("--quiet", dest="log_level", action="store_const", const="warning", default=default,
                        help="print only warnings, errors and the final summary (= --log-level warning)")


SUBCOMMANDS = (_add_run_parser, _add_stage_parser, _add_render_parser, _add_comp_parser, _add_package_parser,
               _add_status_parser, _add_methods_parser, _add_batch_parser,
               _add_bench_parser, _add_eval_parser)


def build_parser() -> argparse.ArgumentParser:
    """The ``depthlight`` parser: ``--version``, the log flags and one
    subparser per command (:data:`SUBCOMMANDS`), all of class :class:`_Parser`."""
    from depthlight_usd.version import __version__

    parser = _Parser(
        prog=PROG,
        description="DepthLight-USD: light virtual objects with a photo's own light. One photo -> 360 HDR "
                    "panorama -> depth -> emissive mesh -> a USD shot with camera, emitter, shadow catchers "
                    "and objects, ready for usdview, Houdini or the Mitsuba delegate.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"depthlight-usd {__version__}")
    _add_log_flags(parser, default="info")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add_subcommand in SUBCOMMANDS:
        _add_log_flags(add_subcommand(sub), default=argparse.SUPPRESS)
    return parser


class _StdoutHandler(logging.StreamHandler):
    """Records as bare messages on the ``sys.stdout`` of the moment it is made,
    written above a live progress bar there."""

    def __init__(self):
        super().__init__(sys.stdout)
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        with live_bar_cleared(self.stream):
            super().emit(record)


@contextmanager
def logging_to_stdout(level: str):
    """Show :data:`LOGGER`'s records of ``level`` and above on stdout for the
    ``with`` block, then put the logger back as it was (``main`` leaves no
    handler behind when a process calls it many times, as the tests do).

    Parameters
    ----------
    level : str
        A key of :data:`LOG_LEVELS`.
    """
    handler, previous_level = _StdoutHandler(), LOGGER.level
    LOGGER.addHandler(handler)
    LOGGER.setLevel(LOG_LEVELS[level])
    try:
        yield LOGGER
    finally:
        LOGGER.removeHandler(handler)
        LOGGER.setLevel(previous_level)


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 1


def main(argv=None) -> int:
    from depthlight_usd.errors import DepthLightError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or the one line of _Parser.error
        return 0 if exc.code in (0, None) else 1
    handlers = {"run": _cmd_run, "stage": _cmd_stage, "render": _cmd_render, "comp": _cmd_comp, "package": _cmd_package,
                "status": _cmd_status, "methods": _cmd_methods, "bench": _cmd_bench, "eval": _cmd_eval,
                "batch": _cmd_batch}
    if args.command is None:
        parser.print_help()
        return 0
    try:
        _check_plugin_path()
        with logging_to_stdout(args.log_level), stderr.owned_by_command():
            return handlers[args.command](args)
    except DepthLightError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:  # main() called in-process; the depthlight command takes signals in core.interrupts
        return _fail("interrupted; the shot is as it was, or complete if the interrupt came after its commit")
    except OSError as exc:  # outside a shot's transaction (e.g. an eval or bench report folder)
        where = f" {exc.filename}" if exc.filename else ""
        return _fail(f"cannot write or read{where}: {exc.strerror or exc} (check the path, its permissions and the "
                     f"free disk space)")
    except Exception as exc:  # a bug: one line, the traceback only when asked for
        from depthlight_usd.usd.layers import plugin_problem

        if plugin_problem(str(exc)):  # not a bug: the environment's USD plugins
            return _fail(plugin_problem(str(exc)))
        if str(getattr(args, "log_level", "") or "").lower() == "debug":
            traceback.print_exc(file=sys.stderr)  # the logging handler is gone by now: straight to stderr
        return _fail(f"internal error {type(exc).__name__}: {' '.join(str(exc).split())[:300]} (a bug: please "
                     f"report it with the command line; --log-level debug shows the traceback)")


def _check_plugin_path() -> None:
    """``PXR_PLUGINPATH_NAME`` entries (folders holding a ``plugInfo.json``, or
    that file) that are FIFOs or devices would block USD's plugin scan, with
    the GIL held, at the first USD call: refused in one line first."""
    import os

    from depthlight_usd.core.files import special_kind
    from depthlight_usd.errors import InputFileError

    for entry in filter(None, os.environ.get("PXR_PLUGINPATH_NAME", "").split(os.pathsep)):
        for path in (Path(entry), Path(entry) / "plugInfo.json"):
            kind = special_kind(path)
            if kind is not None and kind != "a folder":
                raise InputFileError(f"PXR_PLUGINPATH_NAME names {path}, which is {kind}, not a plugInfo.json: take "
                                     f"it out of the variable")


def _caches_without_home() -> None:
    """With ``HOME`` unset or read-only (a farm's service account), Dr.Jit
    (its kernel cache) and matplotlib (its font cache) each print warnings
    and work without a cache; point them at one in the temp folder instead,
    unless the user chose one (``DRJIT_CACHE_DIR``, ``MPLCONFIGDIR``)."""
    import os
    import tempfile

    home = os.environ.get("HOME")
    if home and os.access(home, os.W_OK):
        return
    base = Path(tempfile.gettempdir()) / f"depthlight-cache-{os.getuid()}"
    for variable, name in (("DRJIT_CACHE_DIR", "drjit"), ("MPLCONFIGDIR", "matplotlib")):
        if variable not in os.environ:
            try:
                (base / name).mkdir(parents=True, exist_ok=True, mode=0o700)
            except OSError:
                continue  # no cache then: the library says so itself
            os.environ[variable] = str(base / name)


def entry() -> None:
    """The ``depthlight`` command: interrupts are taken by
    :mod:`depthlight_usd.core.interrupts` before anything heavy is imported."""
    from depthlight_usd.core import interrupts

    interrupts.install()
    _caches_without_home()
    for stream in (sys.stdout, sys.stderr):  # a path the locale's encoding cannot show (LC_ALL=C, PYTHONUTF8=0)
        if hasattr(stream, "reconfigure"):  # prints escaped, not as an internal UnicodeEncodeError
            stream.reconfigure(errors="backslashreplace")
    sys.exit(main())


if __name__ == "__main__":
    entry()

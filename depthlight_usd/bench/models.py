"""``depthlight bench --onnx``: seconds per stage of the ONNX path on this CPU.

Real networks cannot be downloaded here, so the benchmark builds stand-ins
of realistic size with random (seeded) weights, and saves them to a
temporary folder:

- depth: an encoder-decoder of 3x3 convolutions (3 -> 64 stride 2 -> 128
  stride 2 -> 4 x 128 -> 1, then bilinear upsampling) at 518 x 518: 23 GFLOP
  a tile (Depth Anything V2 Small, a ViT-S/14 with a DPT head, is about
  4x that), plus
  an analytic term (``2 R`` of the sRGB input) so that on the benchmark's
  box-room panorama the expected distance is known and the error is printed;
- hdr and inpainting: three 3x3 convolutions (-> 32 -> 32 -> 3) at the
  panorama's full size, on top of the identity (hdr) or the mean fill
  (inpainting).

Each is timed on the preset's panorama size (``--preset``, default
preview), best of ``--repeats``; the first call's session creation is timed
separately.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import interrupts
from depthlight_usd.errors import InvalidParameterError


def _onnx():
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise InvalidParameterError("bench --onnx builds its models with the onnx package: "
                                    "pip install onnx (or pip install -e .[test])") from None
    return onnx, TensorProto, helper, numpy_helper


class _Graph:
    """A small builder of float conv graphs."""

    def __init__(self, seed: int):
        self.nodes, self.init, self.rng, self.count = [], [], np.random.default_rng(seed), 0

    def name(self, stem):
        self.count += 1
        return f"{stem}{self.count}"

    def const(self, values):
        _, _, _, numpy_helper = _onnx()
        name = self.name("c")
        self.init.append(numpy_helper.from_array(np.asarray(values, np.float32), name))
        return name

    def op(self, kind, inputs, **attrs):
        _, _, helper, _ = _onnx()
        out = self.name(kind.lower())
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def ints(self, values):
        _, _, _, numpy_helper = _onnx()
        name = self.name("i")
        self.init.append(numpy_helper.from_array(np.asarray(values, np.int64), name))
        return name

    def conv(self, x, c_in, c_out, stride=1, relu=True):
        w = self.const(self.rng.normal(0, np.sqrt(2.0 / (9 * c_in)), (c_out, c_in, 3, 3)) * 0.1)
        y = self.op("Conv", [x, w], pads=[1, 1, 1, 1], strides=[stride, stride])
        return self.op("Relu", [y]) if relu else y

    def save(self, path, inputs, output, output_shape):
        onnx, TensorProto, helper, _ = _onnx()
        self.nodes.append(helper.make_node("Identity", [output], ["out"]))
        graph = helper.make_graph(self.nodes, "bench",
                                  [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in inputs],
                                  [helper.make_tensor_value_info("out", TensorProto.FLOAT, output_shape)],
                                  self.init)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        onnx.save(model, str(path))
        return Path(path)


def depth_model(path, size_px=518):
    """The depth stand-in (module docstring): ``2 R + 1e-3 convnet(x)``, ``1x1xSxS``."""
    g = _Graph(1)
    mean = g.const(np.array([0.485, 0.456, 0.406]).reshape(1, 3, 1, 1))
    std = g.const(np.array([0.229, 0.224, 0.225]).reshape(1, 3, 1, 1))
    x = g.conv(g.conv("image", 3, 64, 2), 64, 128, 2)
    for _ in range(4):
        x = g.conv(x, 128, 128)
    x = g.op("Resize", [g.conv(x, 128, 1, relu=False), "", "", g.ints([1, 1, size_px, size_px])], mode="linear")
    rgb = g.op("Add", [g.op("Mul", ["image", std]), mean])
    red = g.op("Slice", [rgb, g.ints([0]), g.ints([1]), g.ints([1])])
    out = g.op("Add", [g.op("Mul", [red, g.const(2.0)]), g.op("Mul", [x, g.const(1e-3)])])
    return g.save(path, [("image", [1, 3, size_px, size_px])], out, [1, 1, size_px, size_px])


def image_model(path, kind: str):
    """``kind`` hdr: ``x + 1e-3 convnet(x)``; inpaint: the mean fill + ``1e-3 convnet``."""
    g = _Graph(2)
    if kind == "hdr":
        base, inputs = "ldr", [("ldr", [1, 3, "h", "w"])]
    else:
        known = g.op("Sub", [g.const(1.0), "mask"])
        kept = g.op("Mul", ["image", known])
        total = g.op("ReduceSum", [kept, g.ints([2, 3])], keepdims=1)
        count = g.op("Add", [g.op("ReduceSum", [known, g.ints([2, 3])], keepdims=1), g.const(1e-6)])
        base = g.op("Add", [kept, g.op("Mul", [g.op("Div", [total, count]), "mask"])])
        inputs = [("image", [1, 3, "h", "w"]), ("mask", [1, 1, "h", "w"])]
    x = g.conv(g.conv(base, 3, 32), 32, 32)
    out = g.op("Add", [base, g.op("Mul", [g.conv(x, 32, 3, relu=False), g.const(1e-3)])])
    if kind == "inpaint":
        out = g.op("Clip", [out, g.const(0.0), g.const(1.0)])
    return g.save(path, inputs, out, [1, 3, "h", "w"])


def _best(fn, repeats):
    times, result = [], None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def bench_models(photo, *, preset: str = "preview", repeats: int = 2, fov_deg: float = 90.0,
                 printer=print) -> list:
    from depthlight_usd.bench.rooms import box_room_panorama
    from depthlight_usd.core.presets import get_preset
    from depthlight_usd.models import depth, hdr, inpaint, runtime
    from depthlight_usd.stages.panorama import photo_acescg, project_photo

    width = get_preset(preset).pano_width_px
    size = f"{width}x{width // 2}"
    rows = []
    with interrupts.temporary_folder(prefix="depthlight-bench-") as tmp:
        paths = {"panorama": image_model(Path(tmp) / "inpaint.onnx", "inpaint"),
                 "hdr": image_model(Path(tmp) / "hdr.onnx", "hdr"), "depth": depth_model(Path(tmp) / "depth.onnx")}
        models = {}
        for stage, path in paths.items():
            start = time.perf_counter()
            models[stage] = runtime.load_model(path, stage, "onnx")
            rows.append((stage, "create session", f"{path.stat().st_size / 1024:.0f} KiB model",
                         time.perf_counter() - start, ""))
        seen, mask = project_photo(photo_acescg(photo), fov_deg, 0.0, width)
        seconds, _ = _best(lambda: inpaint.inpaint_panorama(seen, mask, models["panorama"]), repeats)
        rows.append(("panorama", "onnx (2 fills)", f"{size} + wrap pad", seconds, ""))
        seconds, _ = _best(lambda: hdr.ldr_to_hdr(seen, models["hdr"]), repeats)
        rows.append(("hdr", "onnx", size, seconds, ""))
        room, truth = box_room_panorama(width)
        for tiles in depth.LAYOUT_FOV_DEG:
            seconds, est = _best(lambda: depth.panorama_distance(room, 1.5, models["depth"], tiles=tiles), repeats)
            error = float(np.median(np.abs(est / truth - 1)))
            rows.append(("depth", f"onnx {tiles}", f"{len(depth.tile_rotations(tiles))} x 518^2 tiles",
                         seconds, f"median |r/r_true - 1| {error:.1e}"))
    printer(f"ONNX path, {preset} panorama {size}, onnxruntime on {', '.join(runtime.providers())}, "
            f"{runtime.cpu_threads()} threads, best of {repeats}")
    printer(f"{'stage':<10}{'what':<16}{'size':<26}{'seconds':>8}  check")
    for stage, what, detail, seconds, check in rows:
        printer(f"{stage:<10}{what:<16}{detail:<26}{seconds:>8.2f}  {check}")
    return rows

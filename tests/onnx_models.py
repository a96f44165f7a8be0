"""Tiny ONNX graphs built with onnx.helper, standing in for real networks
(no downloads): each computes a known function of its input, so the
pipeline's expected output is known analytically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _save(graph, path: Path, metadata: dict | None = None) -> Path:
    import onnx
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="depthlight-tests")
    model.ir_version = 8
    for key, value in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    path = Path(path)
    onnx.save(model, str(path))
    return path


def _const(name, values, dtype=np.float32):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(values, dtype=dtype), name)


def depth_model(path, *, gain=2.0, shift_per_green=0.7, output_rank=3, input_name="pixel_values",
                output_name="predicted_disparity", size=None, nan=False) -> Path:
    """Disparity = ``gain * R + shift_per_green * mean(G)`` of the *un-normalised*
    sRGB input (ImageNet normalisation undone inside), so a tile's shift depends
    on its content: tiles disagree by an offset the alignment must remove.
    ``output_rank`` 3 -> ``1xHxW``, 4 -> ``1x1xHxW``; ``size`` fixes H = W."""
    from onnx import TensorProto, helper

    h, w = (size, size) if size else ("h", "w")
    nodes = [
        helper.make_node("Mul", ["x", "std"], ["xs"]),
        helper.make_node("Add", ["xs", "mean"], ["rgb"]),
        helper.make_node("Gather", ["rgb", "i0"], ["red"], axis=1),     # 1xHxW
        helper.make_node("Gather", ["rgb", "i1"], ["green"], axis=1),
        helper.make_node("ReduceMean", ["green"], ["green_mean"], axes=[1, 2], keepdims=1),
        helper.make_node("Mul", ["red", "gain"], ["scaled"]),
        helper.make_node("Mul", ["green_mean", "k"], ["offset"]),
        helper.make_node("Add", ["scaled", "offset"], ["disp3"]),
    ]
    last = "disp3"
    if nan:
        nodes.append(helper.make_node("Sqrt", ["minus_one"], ["nan_value"]))
        nodes.append(helper.make_node("Add", [last, "nan_value"], ["disp_nan"]))
        last = "disp_nan"
    if output_rank == 4:
        nodes.append(helper.make_node("Unsqueeze", [last, "axis1"], [output_name]))
    else:
        nodes.append(helper.make_node("Identity", [last], [output_name]))
    out_shape = [1, 1, h, w] if output_rank == 4 else [1, h, w]
    init = [_const("std", np.array(IMAGENET_STD).reshape(1, 3, 1, 1)),
            _const("mean", np.array(IMAGENET_MEAN).reshape(1, 3, 1, 1)),
            _const("i0", 0, np.int64), _const("i1", 1, np.int64),
            _const("gain", gain), _const("k", shift_per_green), _const("axis1", [1], np.int64),
            _const("minus_one", -1.0)]
    nodes[0].input[0] = input_name
    graph = helper.make_graph(nodes, "depth", [helper.make_tensor_value_info(input_name, TensorProto.FLOAT,
                                                                             [1, 3, h, w])],
                              [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, out_shape)], init)
    return _save(graph, path)


def one_channel_model(path) -> Path:
    """A model taking a ``1x1xHxW`` (grey) image: refused where RGB is needed."""
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["grey"], ["out"])], "grey",
                              [helper.make_tensor_value_info("grey", TensorProto.FLOAT, [1, 1, "h", "w"])],
                              [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 1, "h", "w"])])
    return _save(graph, path)


def rank3_input_model(path) -> Path:
    """A model whose input is ``3xHxW`` (no batch axis): refused."""
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["img"], ["out"])], "bad",
                              [helper.make_tensor_value_info("img", TensorProto.FLOAT, [3, "h", "w"])],
                              [helper.make_tensor_value_info("out", TensorProto.FLOAT, [3, "h", "w"])])
    return _save(graph, path)


def hdr_model(path, *, threshold=0.9, boost=8.0, scale=0.5, metadata=None) -> Path:
    """LANet-style stand-in: ``out = scale * x * (1 + boost * relu(x - threshold) / (1 - threshold))``:
    unsaturated pixels scaled by ``scale`` (the pipeline must undo it), bright ones multiplied."""
    from onnx import TensorProto, helper

    nodes = [helper.make_node("Sub", ["ldr", "t"], ["over"]),
             helper.make_node("Relu", ["over"], ["bright"]),
             helper.make_node("Mul", ["bright", "g"], ["gainm1"]),
             helper.make_node("Add", ["gainm1", "one"], ["gainv"]),
             helper.make_node("Mul", ["ldr", "gainv"], ["boosted"]),
             helper.make_node("Mul", ["boosted", "s"], ["hdr"])]
    init = [_const("t", threshold), _const("g", boost / (1 - threshold)), _const("one", 1.0), _const("s", scale)]
    graph = helper.make_graph(nodes, "hdr", [helper.make_tensor_value_info("ldr", TensorProto.FLOAT,
                                                                           [1, 3, "h", "w"])],
                              [helper.make_tensor_value_info("hdr", TensorProto.FLOAT, [1, 3, "h", "w"])], init)
    return _save(graph, path, metadata)


def inpaint_model(path, *, blur_px=0, size=None) -> Path:
    """LaMa-style stand-in: ``out = image (1 - mask) + mean(known image) mask``;
    ``blur_px`` > 0 adds a horizontal box blur of that radius afterwards (a local
    operator, so the panorama seam's continuity shows the wrap padding)."""
    from onnx import TensorProto, helper

    h, w = (size, size * 2) if size else ("h", "w")
    nodes = [helper.make_node("Sub", ["one", "mask"], ["known"]),
             helper.make_node("Mul", ["image", "known"], ["kept"]),
             helper.make_node("ReduceSum", ["kept", "axes"], ["sum_rgb"], keepdims=1),
             helper.make_node("ReduceSum", ["known", "axes"], ["count"], keepdims=1),
             helper.make_node("Add", ["count", "eps"], ["count_eps"]),
             helper.make_node("Div", ["sum_rgb", "count_eps"], ["mean_rgb"]),
             helper.make_node("Mul", ["mean_rgb", "mask"], ["filled"]),
             helper.make_node("Add", ["kept", "filled"], ["joined"])]
    init = [_const("one", 1.0), _const("eps", 1e-6), _const("axes", [2, 3], np.int64)]
    last = "joined"
    if blur_px:
        k = 2 * blur_px + 1
        weight = np.zeros((3, 1, 1, k), np.float32) + 1.0 / k
        init.append(_const("blur_w", weight))
        nodes.append(helper.make_node("Conv", ["joined", "blur_w"], ["blurred"], group=3,
                                      pads=[0, blur_px, 0, blur_px]))
        last = "blurred"
    nodes.append(helper.make_node("Identity", [last], ["inpainted"]))
    graph = helper.make_graph(nodes, "inpaint",
                              [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, h, w]),
                               helper.make_tensor_value_info("mask", TensorProto.FLOAT, [1, 1, h, w])],
                              [helper.make_tensor_value_info("inpainted", TensorProto.FLOAT, [1, 3, h, w])],
                              init)
    return _save(graph, path)

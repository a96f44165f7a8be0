"""ONNX Runtime sessions for the learned methods.

A session is created once per model file (keyed by resolved path, size and
modification time) and reused by every later call in the process. Threads:
``intra_op_num_threads`` = the CPUs this process may run on. Execution
providers: every provider onnxruntime reports available, in its own
priority order (but ``AzureExecutionProvider``, a remote-inference
shim, not a device), with ``CPUExecutionProvider`` last (it always works); if a
session cannot be created with them it is created on the CPU alone.
``DEPTHLIGHT_ORT_PROVIDERS`` (comma-separated names) restricts the list.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthlight_usd.core.cpus import cpu_threads
from depthlight_usd.errors import ModelError

_SESSIONS: dict = {}


@dataclass
class Model:
    """A loaded ONNX model: its session, inputs/outputs and metadata."""

    path: Path
    session: object
    stage: str
    method: str
    providers: list = field(default_factory=list)

    @property
    def inputs(self) -> list:
        return self.session.get_inputs()

    @property
    def outputs(self) -> list:
        return self.session.get_outputs()

    @property
    def metadata(self) -> dict:
        """The model's custom metadata (``metadata_props`` of the ONNX file)."""
        return dict(self.session.get_modelmeta().custom_metadata_map)

    def fail(self, problem: str, fix: str) -> ModelError:
        return ModelError(self.stage, self.method, problem, fix)

    def image_input(self, index: int, channels: int) -> tuple:
        """Name and ``(H, W)`` (ints, or None where dynamic) of input ``index``,
        checked to be ``1 x channels x H x W`` float."""
        if index >= len(self.inputs):
            raise self.fail(f"model {self.path.name} has {len(self.inputs)} input(s), needs {index + 1}",
                            "see docs/models.md for this method's contract")
        arg = self.inputs[index]
        shape = list(arg.shape)
        if len(shape) != 4:
            raise self.fail(f"model input {arg.name!r} has shape {_shape_text(shape)}, expected "
                            f"1x{channels}xHxW", "export the model with a batched NCHW image input")
        if isinstance(shape[1], int) and shape[1] != channels:
            raise self.fail(f"model input {arg.name!r} has {shape[1]} channels, expected {channels}",
                            "see docs/models.md for this method's contract")
        if "float" not in arg.type:
            raise self.fail(f"model input {arg.name!r} is {arg.type}, expected tensor(float)",
                            "export the model with float32 inputs")
        size = tuple(d if isinstance(d, int) and d > 0 else None for d in shape[2:])
        return arg.name, size

    def run(self, feeds: dict) -> list:
        """Outputs for ``feeds`` (name -> float32 array); NaN/Inf is refused."""
        try:
            outputs = self.session.run(None, {k: np.ascontiguousarray(v, dtype=np.float32)
                                              for k, v in feeds.items()})
        except Exception as exc:  # onnxruntime raises its own exception types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise self.fail(f"model {self.path.name} failed to run: {first[:300]}",
                            "check the model's input contract in docs/models.md") from None
        for arg, out in zip(self.outputs, outputs):
            if not np.isfinite(out).all():
                raise self.fail(f"model {self.path.name} output {arg.name!r} has "
                                f"{int((~np.isfinite(out)).sum())} NaN/Inf values",
                                "the model or its export is broken; try it on CPU, or another model file")
        return outputs


def _shape_text(shape) -> str:
    return "x".join(str(d) if isinstance(d, int) else "?" for d in shape)


def providers() -> list:
    """Execution providers to use, best first, CPU last."""
    import onnxruntime as ort

    available = list(ort.get_available_providers())
    wanted = os.environ.get("DEPTHLIGHT_ORT_PROVIDERS")
    if wanted:
        names = [n.strip() for n in wanted.split(",") if n.strip()]
        available = [p for p in available if p in names]
    skip = ("CPUExecutionProvider", "AzureExecutionProvider")
    return [p for p in available if p not in skip] + ["CPUExecutionProvider"]


def load_model(path, stage: str, method: str, option: str = "model") -> Model:
    """The (cached) model at ``path`` for ``stage``'s ``method``.

    ``option`` names the stage option that gave the path, for the messages
    (``--depth-model`` on the command line, ``model`` in a config file).
    """
    flag = f"--{stage}-{option}"
    if not path:
        raise ModelError(stage, method, "no model file given", f"give {flag} PATH to an .onnx file "
                         f"(or '{option} = \"PATH\"' under [{stage}] in the config)")
    resolved = Path(path).expanduser().resolve()
    if not resolved.is_file():
        raise ModelError(stage, method, f"model file not found: {resolved}", f"give {flag} PATH to an .onnx file")
    stat = resolved.stat()
    key = (str(resolved), stat.st_size, stat.st_mtime_ns)
    if key in _SESSIONS:
        cached = _SESSIONS[key]
        return Model(cached.path, cached.session, stage, method, cached.providers)
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = cpu_threads()
    options.log_severity_level = 3
    chosen = providers()
    try:
        session = ort.InferenceSession(str(resolved), sess_options=options, providers=chosen)
    except Exception as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if any(word in text for word in ("Protobuf", "protobuf", "INVALID_GRAPH", "Load model", "ModelProto")):
            raise ModelError(stage, method, f"{resolved.name} is not a valid ONNX model: {text[:200]}",
                             f"give {flag} PATH to an .onnx file, e.g. from torch.onnx.export") from None
        if chosen != ["CPUExecutionProvider"]:
            chosen = ["CPUExecutionProvider"]
            try:
                session = ort.InferenceSession(str(resolved), sess_options=options, providers=chosen)
            except Exception:
                raise ModelError(stage, method, f"cannot load {resolved.name}: {text[:200]}",
                                 "check the file with onnx.checker.check_model") from None
        else:
            raise ModelError(stage, method, f"cannot load {resolved.name}: {text[:200]}",
                             "check the file with onnx.checker.check_model") from None
    model = Model(resolved, session, stage, method, session.get_providers())
    _SESSIONS[key] = model
    return model


def nchw(image_hwc: np.ndarray) -> np.ndarray:
    """``(H, W, C)`` -> ``(1, C, H, W)`` float32."""
    return np.ascontiguousarray(np.asarray(image_hwc, np.float32).transpose(2, 0, 1)[None])


def hwc(tensor: np.ndarray, channels: int, model: Model, what: str) -> np.ndarray:
    """``(1, C, H, W)`` (or ``(1, H, W)`` / ``(H, W)`` when ``channels`` is 1) -> ``(H, W, C)``."""
    arr = np.asarray(tensor, dtype=np.float32)
    if channels == 1 and arr.ndim in (2, 3, 4):
        while arr.ndim > 2 and arr.shape[0] == 1:
            arr = arr[0]
        if arr.ndim == 2:
            return arr[:, :, None]
    elif arr.ndim == 4 and arr.shape[0] == 1 and arr.shape[1] == channels:
        return arr[0].transpose(1, 2, 0)
    wanted = "1xHxW or 1x1xHxW" if channels == 1 else f"1x{channels}xHxW"
    raise model.fail(f"model {what} has shape {'x'.join(map(str, arr.shape))}, expected {wanted}",
                     "see docs/models.md for this method's contract")

"""Stage records: what a stage was run on, so a re-run can skip it.

A record is a JSON-able dict ``{stage, version, method, params, inputs, hash}``
where ``inputs`` maps each input file (relative to the shot, or absolute for
the user's own files) to the SHA-256 of its content, and ``hash`` is the
SHA-256 of everything else. It is stored with the stage's primary output: in
``customLayerData["depthlight"]`` of a USD layer, or as the header attribute
``depthlight:record`` of an EXR/PNG.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from depthlight_usd.version import __version__

_CHUNK = 1 << 20


def file_digest(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def make_record(stage: str, version: int, method: str | None, params: dict, inputs: dict) -> dict:
    """A record with its hash; ``params`` must be JSON-able."""
    body = {
        "stage": stage,
        "version": version,
        "method": method,
        "params": params,
        "inputs": inputs,
    }
    canonical = json.dumps(body, sort_keys=True, default=str)
    body["hash"] = hashlib.sha256(canonical.encode()).hexdigest()
    body["tool"] = f"depthlight-usd {__version__}"
    return json.loads(json.dumps(body, default=str))


def read_layer_record(path) -> dict | None:
    """The record in a USD layer's ``customLayerData``, or None."""
    if not Path(path).exists():
        return None
    from pxr import Sdf

    # OpenAsAnonymous reads the file afresh (FindOrOpen could return a cached,
    # stale copy of a layer rewritten since).
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    if layer is None:
        return None
    data = layer.customLayerData.get("depthlight")
    if not data:
        return None
    return json.loads(data["record"]) if "record" in data else None


def layer_record_data(record: dict) -> dict:
    """The ``customLayerData["depthlight"]`` entry for a record: the readable
    fields plus the whole record as JSON."""
    return {
        "stage": record["stage"],
        "method": record["method"] or "",
        "hash": record["hash"],
        "record": json.dumps(record, sort_keys=True),
    }

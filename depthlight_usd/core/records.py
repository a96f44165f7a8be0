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

from depthlight_usd.core.files import require_regular_file, special_kind
from depthlight_usd.errors import ShotStateError
from depthlight_usd.version import __version__

_CHUNK = 1 << 20


def file_digest(path) -> str:
    """SHA-256 (hex) of a file's bytes (a FIFO or device: InputFileError, never a read that blocks)."""
    require_regular_file(path, "input")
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
    from pxr import Sdf, Tf

    # OpenAsAnonymous reads the file afresh (FindOrOpen could return a cached,
    # stale copy of a layer rewritten since).
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Tf.ErrorException:
        return None  # a damaged (e.g. truncated) layer holds no record: its stage runs again
    if layer is None:
        return None
    data = layer.customLayerData.get("depthlight")
    if not data:
        return None
    try:
        return json.loads(data["record"]) if "record" in data else None
    except (ValueError, TypeError):
        return None


def layer_record_data(record: dict) -> dict:
    """The ``customLayerData["depthlight"]`` entry for a record: the readable
    fields plus the whole record as JSON."""
    return {
        "stage": record["stage"],
        "method": record["method"] or "",
        "hash": record["hash"],
        "record": json.dumps(record, sort_keys=True),
    }


#: the shot's manifest: the SHA-256 of every stage output as the stage wrote it (hand edits show as a mismatch)
MANIFEST = ".depthlight/outputs.json"


def read_manifest(shot_dir, strict: bool = False) -> dict:
    """``relative path -> {"sha256", "stage"}`` of the outputs the stages
    wrote ({} for a shot without a manifest, e.g. another tool's or one made
    before manifests). ``strict``: a manifest that is there but unreadable
    raises :class:`ShotStateError` (hand edits could no longer be told from
    the stages' own files) instead of counting as none."""
    path = Path(shot_dir) / MANIFEST
    try:
        files = json.loads(path.read_text()).get("files", {})
        if not isinstance(files, dict) or not all(isinstance(v, dict) and isinstance(v.get("sha256"), str)
                                                  for v in files.values()):
            raise ValueError("an entry without its sha256")
        return dict(files)
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, AttributeError) as err:
        if strict:
            raise ShotStateError(f"{path} is damaged ({' '.join(str(err).split())[:80]}): files edited by hand can no "
                                 f"longer be told from the stages' own, so nothing was replaced; pass "
                                 f"--force-overwrite to replace them and write the manifest again") from None
        return {}


def write_manifest(shot_dir, files: dict) -> None:
    """Replace the manifest (written beside, then renamed: never half written)."""
    path = Path(shot_dir) / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(json.dumps({"version": 1, "files": files}, indent=1, sort_keys=True))
    tmp.replace(path)


def edited_files(shot_dir, rels) -> list:
    """Those of ``rels`` that exist and differ from what their stage wrote
    (per the manifest): edited by hand or by another tool."""
    manifest = read_manifest(shot_dir, strict=True)
    edited = []
    for rel in rels:
        full = Path(shot_dir) / rel
        entry = manifest.get(rel)
        if entry and full.exists() and (special_kind(full) is not None or file_digest(full) != entry.get("sha256")):
            edited.append(rel)  # a FIFO or folder in a file's place is an edit too (and is never read)
    return edited

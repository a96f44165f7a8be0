"""Reading USD layers a user may have damaged: one line saying what is wrong,
USD's own warnings kept off stderr."""

from __future__ import annotations

from pathlib import Path

from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.errors import ShotStateError


def plugin_problem(error_text: str) -> str | None:
    """One line when a USD error is a plugin's that ``PXR_PLUGINPATH_NAME``
    brought in (a broken ``plugInfo.json``: USD then reads no layer at all,
    and the shot is not to blame), else None."""
    import os

    marks = ("Plugin info file", "Registration failed for schema type", "Failed to load plugin")
    lines = [line.strip() for line in str(error_text).splitlines() if any(m in line for m in marks)]
    if not lines:
        return None
    said = " ".join(lines[0].split(" : ", 1)[-1].strip("'").split())[:300]
    where = os.environ.get("PXR_PLUGINPATH_NAME")
    fix = (f"fix the plugin it names or take it out of PXR_PLUGINPATH_NAME (now {where!r})" if where else
           "the USD install is damaged: reinstall usd-core")
    return f"USD cannot load its plugins: {said}; {fix}; the shot is not the problem"


#: layers :func:`check_layer_files` follows at most (a shot has about 10; an asset library more)
MAX_LAYER_FILES = 2000


def check_layer_files(usd_path: Path) -> None:
    """Every file the layer at ``usd_path`` names, through its sublayers,
    references and payloads (``UsdUtils.ExtractExternalReferences``, which
    reads one layer without composing any other), is a regular file where it
    exists: a FIFO or device there would block USD's ``open()`` with the GIL
    held, so no interrupt could end the process. Raises InputFileError in one
    line naming it."""
    import os

    from pxr import Tf, UsdUtils

    from depthlight_usd.core.files import require_regular_file, special_kind
    from depthlight_usd.errors import InputFileError

    require_regular_file(usd_path, "USD file")
    todo, seen = [(Path(usd_path).absolute(), None)], set()
    while todo and len(seen) < MAX_LAYER_FILES:
        path, named_in = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        kind = special_kind(path)
        if kind is not None:
            raise InputFileError(f"{path} (named in {named_in}) is {kind}, not a regular file: point the layer at a "
                                 f"file, or re-run the stage that writes it")
        if not path.is_file() or path.suffix.lower() not in (".usd", ".usda", ".usdc"):
            continue
        try:
            with native_stderr_silenced():
                sublayers, references, payloads = UsdUtils.ExtractExternalReferences(str(path))
        except Tf.ErrorException:
            continue  # unreadable: composing it says so in one line
        for asset in [*sublayers, *references, *payloads]:
            if asset and "://" not in asset and not asset.startswith("@"):
                todo.append((Path(os.path.normpath(path.parent / asset)), path.name))


def composition_problem(usd_path: Path) -> str | None:
    """USD's first composition error of the stage at ``usd_path`` (a syntax
    error, a missing sublayer, reference or payload, a cycle) as one line,
    or None when it composes cleanly."""
    from pxr import Tf, Usd

    check_layer_files(usd_path)
    with native_stderr_silenced():
        try:
            stage = Usd.Stage.Open(str(usd_path))
        except Tf.ErrorException as exc:
            if plugin_problem(str(exc)):
                raise ShotStateError(plugin_problem(str(exc))) from None
            lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
            said = next((line.split(" : ", 1)[-1] for line in lines if " : " in line), lines[0] if lines else "")
            return said.strip("'").strip() or "it cannot be parsed"
        errors = stage.GetCompositionErrors() if stage is not None else []
    if stage is None:
        return "it cannot be opened"
    if errors:
        return " ".join(str(errors[0]).split())
    return None


def open_shot_layer(shot_usda: Path):
    """``shot.usda`` as a fresh anonymous ``Sdf.Layer`` (read from disk, not
    USD's cache), or :class:`ShotStateError` in one line when USD cannot read it."""
    from pxr import Sdf, Tf

    try:
        with native_stderr_silenced():
            layer = Sdf.Layer.OpenAsAnonymous(str(shot_usda))
    except Tf.ErrorException as exc:
        if plugin_problem(str(exc)):
            raise ShotStateError(plugin_problem(str(exc))) from None
        layer = None
    if layer is None:
        raise ShotStateError(f"{shot_usda} cannot be read as a USD layer; fix it or re-create the shot with "
                             f"'depthlight run'")
    return layer


def opinions_digest(usd_path: Path) -> str:
    """SHA-256 of a layer's opinions: its text with ``customLayerData``
    left out, where DepthLight records each stage's run (a record rewritten
    changes nothing a render reads; a hand edit of a prim, a sublayer or the
    stage metadata changes this)."""
    import hashlib

    layer = open_shot_layer(Path(usd_path))
    layer.customLayerData = {}
    return hashlib.sha256(layer.ExportToString().encode()).hexdigest()


def input_digest(full: Path, rel: str) -> str:
    """The digest a stage records for its input ``rel`` (at ``full``): the
    root layer ``shot.usda`` by its opinions (:func:`opinions_digest`), any
    other file by its bytes."""
    from depthlight_usd.core import layout
    from depthlight_usd.core.records import file_digest

    return opinions_digest(full) if str(rel) == layout.SHOT else file_digest(full)

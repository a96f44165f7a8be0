"""Reading USD layers a user may have damaged: one line saying what is wrong,
USD's own warnings kept off stderr."""

from __future__ import annotations

from pathlib import Path

from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.errors import ShotStateError


def composition_problem(usd_path: Path) -> str | None:
    """USD's first composition error of the stage at ``usd_path`` (a syntax
    error, a missing sublayer, reference or payload, a cycle) as one line,
    or None when it composes cleanly."""
    from pxr import Tf, Usd

    with native_stderr_silenced():
        try:
            stage = Usd.Stage.Open(str(usd_path))
        except Tf.ErrorException as exc:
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
    except Tf.ErrorException:
        layer = None
    if layer is None:
        raise ShotStateError(f"{shot_usda} cannot be read as a USD layer; fix it or re-create the shot with "
                             f"'depthlight run'")
    return layer

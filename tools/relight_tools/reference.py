"""``relight reference``: ground truth with exactly the spec's shading model, by Mitsuba path tracing.

Re-shadable surfaces get the ``relight`` BSDF (:mod:`relight_tools.bsdf`) of their effective material
under the Look (look.md §5: the Look's fields over the scene's material); lights keep the scene's
radiance, which is the bundle's L_e (same mapping as the bake), times the Look's colorMultiplier and
intensityMultiplier. Surfaces are named like the bake names them (:func:`relight_tools.scene.prim_name`
of the shape id), so a Look written for a baked bundle applies to its scene unchanged.

Modes:

* ``direct_only``: Mitsuba's ``direct`` integrator with emitter sampling only (``emitter_samples`` 1,
  ``bsdf_samples`` 0 per pixel sample): the same area-form estimator as shading.md §11 with fresh
  light samples per pixel sample, to compare with the ``direct`` composite mode on re-shadable
  surfaces (other surfaces and visible emitters are rendered too; mask them when comparing);
* full: the ``path`` integrator with ``max_depth`` (indirect light), to compare with ``delta`` mode.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .render import render_image
from .scene import SceneError, load_scene, prim_name

__all__ = ["ReferenceOptions", "render_reference", "read_look", "write_reference"]


@dataclass
class ReferenceOptions:
    spp: int = 256
    direct_only: bool = False
    max_depth: int = 8
    seed: int = 0
    progress: bool = True


def read_look(path: str | os.PathLike) -> dict:
    """Read and schema-check a Look file (spec/look.schema.json); raises ValueError naming the problem."""
    import jsonschema

    from relight.look import look_schema

    p = os.path.abspath(os.fspath(path))
    try:
        with open(p, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{p}: look file not found") from None
    except ValueError as e:
        raise ValueError(f"{p}: not JSON: {e} (RB-LOOK-001)") from None
    errs = sorted(jsonschema.Draft202012Validator(look_schema()).iter_errors(doc), key=lambda e: list(e.path))
    if errs:
        e = errs[0]
        raise ValueError(f"{p}: at /{'/'.join(str(x) for x in e.path)}: {e.message} (RB-LOOK-001)")
    return doc


def render_reference(scene_path: str | os.PathLike, look: str | os.PathLike | dict | None,
                     options: ReferenceOptions | None = None, surfaces: list[str] | None = None,
                     look_dir: str | None = None) -> np.ndarray:
    """Render the reference image, float64 [H, W, 3] linear RGB.

    ``look``: a Look file, an in-memory Look (map paths relative to ``look_dir``) or None (the scene's
    own materials). ``surfaces``: shape ids to treat as re-shadable (default: the shapes the Look names
    and every shape whose BSDF is already ``relight``)."""
    from .mitsuba_env import mitsuba

    o = options or ReferenceOptions()
    if o.spp < 1 or o.max_depth < 1:
        raise ValueError("spp and max_depth must be >= 1")
    mi = mitsuba()
    if isinstance(look, (str, os.PathLike)):
        look_dir = os.path.dirname(os.path.abspath(os.fspath(look)))
        doc = read_look(look)
    else:
        doc = look or {}
    path = os.path.abspath(os.fspath(scene_path))
    if not os.path.isfile(path):  # before Mitsuba's parser, whose error is a RuntimeError
        raise SceneError(path, None, "scene file not found" if not os.path.exists(path) else "not a file",
                         "give a Mitsuba 3 scene XML file")
    look_surfaces = dict(doc.get("surfaces") or {})
    if surfaces is None:
        probe = mi.load_file(path, optimize=False)
        by_name = {prim_name(s.id(), ""): s.id() for s in probe.shapes() if s.id()}
        chosen = [s.id() for s in probe.shapes() if type(s.bsdf()).__name__ == "RelightBSDF" and not s.is_emitter()]
        for name in look_surfaces:
            if name not in by_name:
                raise SceneError(path, None, f"the look names surface {name!r}, which is no shape of the scene",
                                 f"shapes: {', '.join(sorted(by_name))}")
            if by_name[name] not in chosen:
                chosen.append(by_name[name])
        surfaces = chosen
        del probe
    if not surfaces:
        raise SceneError(path, None, "no re-shadable surface: the scene has no 'relight' BSDF and the look names none",
                         "pass --surfaces ID[,ID...]")
    info = load_scene(path, surfaces, look_surfaces, look_dir)
    light_doc = dict(doc.get("lights") or {})
    params = mi.traverse(info.scene)
    changed = False
    for light in info.lights:
        d = light_doc.pop(light.name, None)
        if not d:
            continue
        mult = np.asarray(d.get("colorMultiplier", [1.0, 1.0, 1.0]), np.float64) * float(d.get("intensityMultiplier", 1.0))
        key = f"{light.shape_id}.emitter.radiance.value"
        params[key] = mi.Color3f(*(np.asarray(light.radiance) * mult).tolist())
        changed = True
    if light_doc:
        raise SceneError(path, None, f"the look names lights the scene does not have: {sorted(light_doc)}",
                         f"lights: {', '.join(l.name for l in info.lights)}")
    if changed:
        params.update()
    if o.direct_only:
        integ = mi.load_dict({"type": "direct", "emitter_samples": 1, "bsdf_samples": 0})
    else:
        integ = mi.load_dict({"type": "path", "max_depth": int(o.max_depth)})
    return render_image(mi, info.scene, info.camera, integ, o.spp, o.seed, o.progress,
                        "reference (direct)" if o.direct_only else "reference")


def write_reference(out: str | os.PathLike, img: np.ndarray) -> Path:
    from relight.imageio import write_exr_rgb

    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_exr_rgb(p, img.astype(np.float32))
    return p

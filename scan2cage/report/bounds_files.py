"""The ``bounds`` folder: P⁻ and P⁺ as files, ``bounds.json`` and ``bounds.png``.

:func:`write_bounds` fills a temporary directory next to the output and renames
it into place at the end, so a failure never leaves a half-written output.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import MultiPolygon

from scan2cage.geometry.planar import polygon_to_geojson
from scan2cage.output import commit_dir, json_default, make_temp_dir, write_error
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.pipeline import bound_shapes
from scan2cage.report.plot_bounds import plot_bounds

__all__ = ["BOUNDS_FORMAT_VERSION", "surface_geojson", "write_bounds"]

BOUNDS_FORMAT_VERSION = 1


def _geojson(geom: Any, bound: str) -> dict[str, Any]:
    polys = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and not p.is_empty]
    out = polygon_to_geojson(MultiPolygon(polys))
    out["features"][0]["properties"] = {"bound": bound, "units": "m"}
    return out


def surface_geojson(surface: Any) -> dict[str, Any]:
    """The observed surface elements as GeoJSON LineStrings, each with its ``tolerance`` (m)."""
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"tolerance": float(w), "units": "m"},
         "geometry": {"type": "LineString", "coordinates": seg.tolist()}}
        for seg, w in zip(surface.vertices, surface.tolerance, strict=True)]}


def write_bounds(bounds: Bounds, out_dir: str | os.PathLike[str], *,
                 extra: Callable[[Path], Any] | None = None) -> Path:
    """Write ``inner``/``outer`` (.geojson in 2D, .ply in 3D), ``bounds.json`` and ``bounds.png``,
    and the observed surface with each element's tolerance (``surface.geojson``, 2D).
    ``extra`` writes more into the finished folder before it is put in place (the
    ``bounds`` command's scene.mcap), so its failure too leaves nothing.

    An existing ``out_dir`` is replaced only once everything is written.
    """
    out = Path(out_dir)
    tmp = make_temp_dir(out)
    try:
        inner, outer = bound_shapes(bounds)
        files = {}
        if bounds.dimension == 2:
            for name, geom in (("inner", inner), ("outer", outer)):
                (tmp / f"{name}.geojson").write_text(json.dumps(_geojson(geom, name)))
                files[name] = f"{name}.geojson"
            measures = {"inner_area_m2": inner.area, "outer_area_m2": outer.area}
            if bounds.surface is not None:
                (tmp / "surface.geojson").write_text(json.dumps(surface_geojson(bounds.surface)))
                files["surface"] = "surface.geojson"
        else:
            for name, mesh in (("inner", inner), ("outer", outer)):
                if len(mesh.faces) == 0:  # no file: a PLY of 0 vertices is one many readers
                    files[name] = None    # (Open3D) refuse; bounds.json says it is empty
                    continue
                mesh.export(tmp / f"{name}.ply", file_type="ply")
                files[name] = f"{name}.ply"
            measures = {"inner_volume_m3": float(abs(inner.volume)) if len(inner.faces) else 0.0,
                        "outer_volume_m3": float(abs(outer.volume)) if len(outer.faces) else 0.0}
        doc = {
            "format": "scan2cage.bounds", "version": BOUNDS_FORMAT_VERSION,
            "dimension": bounds.dimension, "units": "m", "roi": list(bounds.roi),
            "files": files, "assumptions": bounds.assumptions.to_dict(),
            "exported": measures, **bounds.stats,
        }
        (tmp / "bounds.json").write_text(json.dumps(doc, indent=2, default=json_default))
        plot_bounds(bounds, tmp / "bounds.png")
        if extra is not None:
            extra(tmp)
        commit_dir(tmp, out, "bounds")
    except OSError as exc:  # a full disk, a folder gone read-only
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(out, exc) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

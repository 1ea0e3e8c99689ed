"""Run parameters: from flags, a TOML file, the log's metadata or defaults — each with its source.

A *setting* is what the user chose (a flag beats the config file); the
*resolved* parameters add what the log declares (a synthetic log's
``generation.json`` states the sensor's and object's assumptions: its spec)
and derived or default values. Every resolved value is written with where it
came from: ``flag``, ``config``, ``log``, ``derived`` or ``default``.

The TOML file holds run parameters at the top level and the bounds'
assumptions in an ``[assumptions]`` table::

    fingers = 3
    ceiling = 0.01
    [assumptions]
    range_noise = 0.003

>>> s = settings_from({"fingers": 3}, {"fingers": 4, "assumptions": {"range_noise": 0.002}})
>>> s["fingers"], s["assumptions"]["range_noise"]
({'value': 3, 'source': 'flag'}, {'value': 0.002, 'source': 'config'})
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scan2cage.cage.budget import RUN_ROADMAP_VERTICES, RUN_WIDEN_MAX
from scan2cage.cage.options import SolverOptions
from scan2cage.errors import InvalidInput
from scan2cage.geometry.box_margin import BOX_MARGIN, BOX_MARGIN_RANGE, check_box_margin
from scan2cage.geometry.simplify_options import MIN_FACETS, SimplifyOptions
from scan2cage.perception.assumptions import SensorAssumptions

__all__ = [
    "ASSUMPTION_NAMES",
    "RUN_DEFAULTS",
    "RUN_PARAMETERS",
    "SLICE_THICKNESS",
    "LogFacts",
    "RunConfig",
    "RunParameter",
    "check_setting",
    "load_config_file",
    "resolve_config",
    "settings_from",
]

#: The slab's default thickness in metres for caging a slice of 3D bounds: the height of a
#: finger pad. A slab of positive thickness lets the observed surface bar the cylinder
#: fingers (an element within w of the object counts only where its points stay w inside
#: the slab: 2w < thickness, scan2cage.perception.slicing); a plane (thickness 0) has no
#: barriers, only P⁻.
SLICE_THICKNESS = 0.02

def read_int(text: str) -> int:
    """A flag's whole number (ValueError saying what was expected)."""
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"expected a whole number, got {text!r}") from None


def read_float(text: str) -> float:
    """A flag's number; ``inf`` too (ValueError saying what was expected)."""
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"expected a number, got {text!r}") from None


def read_reach(text: str) -> float:
    """A flag's sensor reach in metres (ValueError saying what was expected)."""
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"expected a reach in metres > 0 (inf: unlimited), got {text!r}") \
            from None


def read_box(text: str) -> tuple[float, ...]:
    """A flag's region of interest: 4 (2D) or 6 (3D) comma-separated numbers.

    >>> read_box("0,0,1,2")
    (0.0, 0.0, 1.0, 2.0)
    """
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"BOX must be comma-separated numbers, got {text!r}") from None
    if len(values) not in (4, 6):
        raise ValueError(f"BOX needs 4 numbers (2D: xmin,ymin,xmax,ymax) or 6 "
                         f"(3D: xmin,ymin,zmin,xmax,ymax,zmax), got {len(values)}")
    return values


@dataclass(frozen=True)
class RunParameter:
    """One run parameter: its default, how a flag's text is read, and what ``--help`` says.

    ``read`` turns a flag's text into a value (ValueError if it is none), which is then
    checked as a config file's value is (:func:`check_setting`). ``help`` says what the
    parameter means; ``--help`` adds the default: ``default_help`` where the default is
    found in the log or derived (``default`` None), else the value itself. ``flag`` is
    ``--name-with-dashes`` unless given; ``group`` names the ``--help`` section; a
    ``repeatable`` flag's values make a list.
    """

    name: str
    default: Any
    read: Callable[[str], Any] | None
    help: str
    group: str = "caging"
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    default_help: str | None = None
    flag: str | None = None
    repeatable: bool = False

    @property
    def option(self) -> str:
        """The command-line flag."""
        return self.flag or "--" + self.name.replace("_", "-")

    def help_text(self) -> str:
        """``help`` with the default stated (a switch's default is its absence)."""
        if self.read is None:
            return self.help
        if self.default_help is not None:
            return f"{self.help} (default: {self.default_help})"
        shown = f"{self.default:g}" if isinstance(self.default, float) else self.default
        return f"{self.help} (default {shown})"


#: The box margin's --help (``cage`` states it too)
MARGIN_HELP = (f"box margin around P⁺ as a fraction of its size, {BOX_MARGIN_RANGE[0]:g} to "
               f"{BOX_MARGIN_RANGE[1]:g}: every margin in this range gives the same answer "
               "(tolerances are relative to P⁺'s size); beyond it the box's rounding would "
               "change the answer, so other values are refused")
#: The --help of ``rel_tol`` (``cage`` states it too)
REL_TOL_HELP = "decisions d < d* are taken as d < d* − rel_tol·scale²"
#: The --help section of the CoACD knobs (``cage`` has them too)
MESH_GROUP = "3D meshes: convex pieces (P⁻ only shrinks, P⁺ only grows)"
#: The --help of ``max_tf_gap``'s default (``bounds`` states it too)
MAX_TF_GAP_DEFAULT = ("1.5 × each /tf edge's median sample interval, so one dropped sample is "
                      "caught")
#: The --help of ``scene_object`` (``bounds`` states it too)
OBJECT_HELP = ("3D logs that record no region of interest: bound object K of those found "
               "standing on the largest horizontal plane, largest first; `info` lists them")

#: Every run parameter (``run``, ``batch``, the TOML config): the one place its default,
#: its flag and its help are written. None as a default: taken from the log or derived,
#: see :func:`resolve_config`.
RUN_PARAMETERS: tuple[RunParameter, ...] = (
    RunParameter("fingers", 2, read_int, "number of fingers φ ≥ 2", metavar="N"),
    RunParameter("finger_radius", 0.010, read_float, "finger radius in metres: discs in 2D, "
                 "vertical cylinders in a slice, spheres in 3D; 0: the paper's point fingers",
                 metavar="R"),
    RunParameter("dispersion", "pairwise", str, "pairwise: sum of squared distances of all "
                 "finger pairs (the paper's); ring: neighbours on a cycle only, solved with OSQP",
                 choices=("pairwise", "ring")),
    RunParameter("ceiling", None, read_float, "largest dispersion the gripper reaches (m²): "
                 "exact below it, much faster", metavar="D",
                 default_help="none, every dispersion exact"),
    RunParameter("margin", BOX_MARGIN, read_float, MARGIN_HELP, metavar="M"),
    RunParameter("rel_tol", SolverOptions.rel_tol, read_float, REL_TOL_HELP, metavar="TOL"),
    RunParameter("space", "auto", str, "3D logs: cage in 3D ('3d'), in the plane at "
                 "--slice-height ('plane'), or 3D falling back to the plane ('auto'); the "
                 "result says which ran", choices=("auto", "3d", "plane")),
    RunParameter("slice_height", None, read_float, "height (m, fixed frame) of the slab 3D "
                 "logs are caged in", metavar="Z", default_help="halfway between the z-cut "
                 "(else P⁺'s bottom) and P⁺'s top"),
    RunParameter("slice_thickness", SLICE_THICKNESS, read_float, "fingers are vertical "
                 "cylinders through a slab this thick (m) around the slice height; the observed "
                 "surface bars them only where it stays inside the slab by its tolerance; 0: "
                 "the plane, no surface barriers", metavar="H"),
    RunParameter("simplify_tolerance", None, read_float, "2D bounds are simplified by TAU "
                 "metres, P⁻ only shrinking, P⁺ only growing; 0: off", metavar="TAU",
                 default_help=f"one grid cell, at most a tenth of the finger radius, widened "
                 f"by √2 steps up to {RUN_WIDEN_MAX:g}× while the roadmap would exceed "
                 f"{RUN_ROADMAP_VERTICES:,} vertices, with a warning"),
    RunParameter("roi", None, read_box, "region of interest in the fixed frame, metres: "
                 "xmin,ymin,xmax,ymax (2D) or xmin,ymin,zmin,xmax,ymax,zmax (3D)",
                 group="bounds", metavar="BOX", default_help="the log's scan2cage.scene "
                 "metadata"),
    RunParameter("fixed_frame", None, str, "frame the bounds are expressed in",
                 group="bounds", metavar="FRAME", default_help="the log's scene metadata, "
                 "else the root of the TF tree"),
    RunParameter("topics", None, str, "read only this range topic; repeatable",
                 group="bounds", metavar="TOPIC", flag="--topic", repeatable=True,
                 default_help="every topic of a supported type"),
    RunParameter("z_cut", None, read_float, "3D: ignore everything below this height in the "
                 "fixed frame: a table top under the object", group="bounds", metavar="Z",
                 default_help="a synthetic log's declared table height, else none"),
    RunParameter("max_range", math.inf, read_reach, "reach of PointCloud2 sensors, which do "
                 "not record it, in metres; inf: unlimited", group="bounds", metavar="M",
                 default_help="unlimited"),
    RunParameter("max_tf_gap", None, read_float, "never interpolate a pose between TF samples "
                 "farther apart than this; such messages are skipped and counted",
                 group="bounds", metavar="SECONDS", default_help=MAX_TF_GAP_DEFAULT),
    RunParameter("scene_object", 1, read_int, OBJECT_HELP, group="bounds", metavar="K",
                 flag="--object"),
    RunParameter("audit", True, None, "skip the soundness audit against a synthetic log's "
                 "ground truth", flag="--no-audit"),
    RunParameter("audit_samples", 6, read_int, "formations sampled per caging set for the "
                 "audit, besides its representative", metavar="N"),
    RunParameter("coacd_threshold", SimplifyOptions.threshold, read_float, "CoACD concavity "
                 "threshold in (0, 1]: smaller = more, tighter pieces", group=MESH_GROUP,
                 metavar="C"),
    RunParameter("max_convex_hull", SimplifyOptions.max_convex_hull, read_int, "most convex "
                 "pieces per bound", group=MESH_GROUP, metavar="N"),
    RunParameter("max_facets", SimplifyOptions.max_facets, read_int, "most facets per piece: "
                 "fewer = fewer cells, looser bounds", group=MESH_GROUP, metavar="F"),
)
#: Run parameters and their defaults
RUN_DEFAULTS: dict[str, Any] = {p.name: p.default for p in RUN_PARAMETERS}
ASSUMPTION_NAMES = tuple(f.name for f in dataclasses.fields(SensorAssumptions))
_CHOICES = {p.name: p.choices for p in RUN_PARAMETERS if p.choices}
#: generation.json "assumptions" keys → SensorAssumptions fields (range noise separately).
_FROM_GENERATION = {
    "min_wall_thickness_m": "min_thickness",
    "min_feature_radius_m": "min_feature_radius",
    "pose_error_translation_m": "pose_error_translation",
    "pose_error_rotation_rad": "pose_error_rotation",
}
#: Planar grid cell as a fraction of ρ when not chosen: 2D carving is cheap and a cell
#: much smaller than ρ keeps P⁻'s thin certain bands (voxel size is a resolution, any
#: value is sound). P⁺ is rounded outwards by up to a cell's diagonal and the family is
#: simplified by a cell, so with fingers of radius r the caging window loses about 2.4
#: cells on top of the noise: at 0.2 ρ (1 mm for ρ = 5 mm) that was more than a 1 mm
#: range noise costs, and a U or a gear scanned with ε = 1 mm lost its caging sets.
_PLANAR_CELL_PER_RHO = 0.1
#: With fingers of radius r the simplification moves C⁻ in by about its tolerance, which
#: costs clearance like a tolerance w does: keep it at most r / 10.
_SIMPLIFY_PER_RADIUS = 10


def load_config_file(path: str | Path) -> dict[str, Any]:
    """The TOML config's contents, checked for unknown keys (InvalidInput names them)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read the config ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise InvalidInput(f"{path}: not a TOML config: not UTF-8 text (byte {exc.start}: "
                           f"{exc.reason})") from exc
    except RecursionError as exc:
        raise InvalidInput(f"{path}: not a TOML config: nested too deeply") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInput(f"{path}: not valid TOML ({exc})") from exc
    unknown = sorted(set(data) - set(RUN_DEFAULTS) - {"assumptions"})
    if unknown:
        raise InvalidInput(f"{path}: unknown keys {unknown}; known: "
                           f"{sorted(RUN_DEFAULTS)} and an [assumptions] table")
    table = data.get("assumptions", {})
    if not isinstance(table, dict):
        raise InvalidInput(f"{path}: 'assumptions' must be a table, found {table!r}")
    bad = sorted(set(table) - set(ASSUMPTION_NAMES))
    if bad:
        raise InvalidInput(f"{path}: unknown assumptions {bad}; known: {list(ASSUMPTION_NAMES)}")
    for name, value in data.items():  # each value on its own; how they combine is checked
        if name == "assumptions":     # once flags and the log's values join them
            continue
        try:
            check_setting(name, value)
        except InvalidInput as exc:
            raise InvalidInput(f"{path}: {exc}") from exc
    defaults = SensorAssumptions()
    for name, value in table.items():
        kind = bool if isinstance(getattr(defaults, name), bool) else float
        if kind is bool and not isinstance(value, bool):
            raise InvalidInput(f"{path}: assumptions.{name} must be true or false, got {value!r}")
        if kind is float and (isinstance(value, bool) or not isinstance(value, int | float)
                              or not math.isfinite(value) or value < 0):
            raise InvalidInput(f"{path}: assumptions.{name} must be a number >= 0, "
                               f"got {value!r}")
    return data


def check_setting(name: str, value: Any) -> None:
    """One run parameter of a config file or a flag, on its own (InvalidInput if not)."""
    if name == "roi" and not (isinstance(value, list | tuple) and len(value) in (4, 6) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise InvalidInput(f"roi must be a list of 4 (2D) or 6 (3D) numbers, got {value!r}")
    if name in ("z_cut", "max_range", "slice_height") and (
            isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value)):
        raise InvalidInput(f"{name} must be a number, got {value!r}")
    if name == "fixed_frame" and not isinstance(value, str):
        raise InvalidInput(f"fixed_frame must be a frame name, got {value!r}")
    if name == "topics" and not (isinstance(value, list | tuple)
                                 and all(isinstance(v, str) for v in value)):
        raise InvalidInput(f"topics must be a list of topic names, got {value!r}")
    try:
        _check(name, value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: {value!r} is not a valid value ({exc})") from exc


def settings_from(flags: dict[str, Any], file: dict[str, Any] | None = None) -> dict[str, Any]:
    """The user's choices: {name: {"value", "source"}}, flags over the config file.

    ``flags`` maps run parameter and assumption names to values, None where not given.
    Assumptions are nested under ``"assumptions"``.
    """
    file = file or {}
    out: dict[str, Any] = {}
    for name in RUN_DEFAULTS:
        if flags.get(name) is not None:
            out[name] = {"value": flags[name], "source": "flag"}
        elif file.get(name) is not None:
            out[name] = {"value": file[name], "source": "config"}
    table = file.get("assumptions", {})
    chosen = {}
    for name in ASSUMPTION_NAMES:
        if flags.get(name) is not None:
            chosen[name] = {"value": flags[name], "source": "flag"}
        elif table.get(name) is not None:
            chosen[name] = {"value": table[name], "source": "config"}
    out["assumptions"] = chosen
    return out


@dataclass(frozen=True)
class LogFacts:
    """What a log declares about itself: dimension, kind of data, a synthetic log's
    generation, the region of interest its ``scan2cage.scene`` metadata records."""

    dimension: int
    kind: str  # "range" or "colour"
    generation: dict[str, Any] | None = None
    scene_roi: tuple[float, ...] | None = None


@dataclass(frozen=True)
class RunConfig:
    """Every resolved parameter of one run, and where each came from."""

    fingers: int
    finger_radius: float
    dispersion: str
    ceiling: float | None
    margin: float
    rel_tol: float
    space: str
    slice_height: float | None
    slice_thickness: float
    simplify_tolerance: float
    roi: tuple[float, ...] | None
    fixed_frame: str | None
    topics: tuple[str, ...] | None
    z_cut: float | None
    max_range: float
    max_tf_gap: float | None
    scene_object: int
    audit: bool
    audit_samples: int
    coacd_threshold: float
    max_convex_hull: int
    max_facets: int
    assumptions: SensorAssumptions
    sources: dict[str, str] = field(default_factory=dict)

    def mesh_options(self) -> dict[str, Any]:
        """The SimplifyOptions of the 3D path (CoACD pieces of the bounds' meshes)."""
        return {"threshold": self.coacd_threshold, "max_convex_hull": self.max_convex_hull,
                "max_facets": self.max_facets}

    def parameters(self) -> dict[str, Any]:
        """{name: {"value", "source"}} for every run parameter (JSON-ready)."""
        out = {}
        for name in RUN_DEFAULTS:
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                value = None
            out[name] = {"value": list(value) if isinstance(value, tuple) else value,
                         "source": self.sources[name]}
        return out

    def assumption_records(self) -> dict[str, Any]:
        """{name: {"value", "source"}} for every assumption the bounds rest on."""
        values = dataclasses.asdict(self.assumptions)
        return {k: {"value": values[k], "source": self.sources[f"assumptions.{k}"]}
                for k in ASSUMPTION_NAMES}


def _generation_assumptions(gen: dict[str, Any]) -> dict[str, tuple[Any, str]]:
    """Assumption values a synthetic log declares, with how each was read."""
    declared = gen.get("assumptions") or {}
    out: dict[str, tuple[Any, str]] = {}
    for key, name in _FROM_GENERATION.items():
        if key in declared:
            out[name] = (float(declared[key]), f"log (generation.json {key})")
    if "range_noise_bound_m" in declared:
        tol = float(declared.get("surface_tolerance_m", 0.0))
        out["range_noise"] = (float(declared["range_noise_bound_m"]) + tol,
                              "log (generation.json range_noise_bound_m + surface_tolerance_m)")
    return out


#: What the count parameters count: (least value, unit) for their messages.
_COUNTED = {"max_convex_hull": (1, "convex piece per bound"),
            "max_facets": (1, "facet per piece")}


def _check(name: str, value: Any) -> Any:
    if name in _CHOICES and value not in _CHOICES[name]:
        raise InvalidInput(f"{name} must be one of {_CHOICES[name]}, got {value!r}")
    if name == "fingers" and (not isinstance(value, int) or isinstance(value, bool)
                              or value < 2):
        raise InvalidInput(f"fingers must be a whole number of at least 2, got {value!r}")
    if name in ("ceiling", "margin", "rel_tol", "max_tf_gap") and value is not None and not (
            isinstance(value, int | float) and value > 0 and math.isfinite(value)):
        raise InvalidInput(f"{name} must be a positive number, got {value!r}")
    if name == "margin" and value is not None:
        check_box_margin(value)
    if name == "finger_radius":
        from scan2cage.geometry.cspace import check_finger_radius

        return check_finger_radius(value)
    if name in ("slice_thickness", "simplify_tolerance") and value is not None and not (
            isinstance(value, int | float) and value >= 0 and math.isfinite(value)):
        raise InvalidInput(f"{name} must be a number >= 0, got {value!r}")
    if name == "coacd_threshold" and not (isinstance(value, int | float) and 0 < value <= 1):
        raise InvalidInput(f"coacd_threshold must be in (0, 1], got {value!r}")
    if name in ("max_convex_hull", "max_facets") and (not isinstance(value, int)
                                                      or isinstance(value, bool) or value < 1):
        raise InvalidInput(f"{name} must be at least {_COUNTED[name][0]} {_COUNTED[name][1]} "
                           f"(a whole number), got {value!r}")
    if name == "max_facets" and value < MIN_FACETS:
        raise InvalidInput(f"max_facets must be at least {MIN_FACETS} facets per piece, got "
                           f"{value!r}")
    if name == "max_range" and value is not None and not value > 0:
        raise InvalidInput(f"max_range must be a reach in metres > 0 (inf: unlimited), got "
                           f"{value!r}")
    if name == "scene_object" and (not isinstance(value, int) or isinstance(value, bool)
                                   or value < 1):
        raise InvalidInput(f"scene_object must be an integer >= 1 (1: the largest object), "
                           f"got {value!r}")
    if name == "audit_samples" and (not isinstance(value, int) or value < 0):
        raise InvalidInput(f"audit_samples must be an integer >= 0, got {value!r}")
    if name in ("roi", "topics") and value is not None:
        return tuple(value)
    return value


def resolve_config(settings: dict[str, Any], facts: LogFacts) -> RunConfig:
    """All parameters of a run on one log: the user's settings, then the log's, then defaults."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    gen = facts.generation or {}
    for name, default in RUN_DEFAULTS.items():
        if name in settings:
            values[name], sources[name] = _check(name, settings[name]["value"]), \
                settings[name]["source"]
        elif name == "z_cut" and facts.dimension == 3 and gen.get("support_plane_z_m") is not None:
            values[name] = float(gen["support_plane_z_m"])
            sources[name] = "log (generation.json support_plane_z_m)"
        else:
            values[name], sources[name] = default, "default"
    chosen = settings.get("assumptions", {})
    declared = _generation_assumptions(gen)
    defaults = SensorAssumptions()
    kwargs: dict[str, Any] = {}
    for name in ASSUMPTION_NAMES:
        key = f"assumptions.{name}"
        if name in chosen:
            kwargs[name], sources[key] = chosen[name]["value"], chosen[name]["source"]
        elif name in declared:
            kwargs[name], sources[key] = declared[name]
        else:
            kwargs[name], sources[key] = getattr(defaults, name), "default"
    if facts.kind == "colour" and "range_noise" not in chosen and "range_noise" not in declared:
        kwargs["range_noise"] = 0.0
        sources["assumptions.range_noise"] = ("derived (colour log: every point carries its own "
                                              "ε from reprojection error, depth and baseline)")
    if facts.dimension == 2 and "voxel_size" not in chosen:
        cell = min(defaults.voxel_size, _PLANAR_CELL_PER_RHO * kwargs["min_feature_radius"])
        if cell != kwargs["voxel_size"]:
            kwargs["voxel_size"] = cell
            sources["assumptions.voxel_size"] = (f"derived ({_PLANAR_CELL_PER_RHO:g} × "
                                                 "min_feature_radius in 2D)")
    assumptions = SensorAssumptions(**kwargs)
    if values["simplify_tolerance"] is None:
        r = values["finger_radius"]
        if 0 < r / _SIMPLIFY_PER_RADIUS < assumptions.voxel_size:
            values["simplify_tolerance"] = r / _SIMPLIFY_PER_RADIUS
            sources["simplify_tolerance"] = f"derived (finger_radius / {_SIMPLIFY_PER_RADIUS})"
        else:
            values["simplify_tolerance"] = assumptions.voxel_size
            sources["simplify_tolerance"] = "derived (1 × voxel_size)"
    return RunConfig(**values, assumptions=assumptions, sources=sources)

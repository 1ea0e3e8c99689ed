"""The ``scan2cage`` command line: thin wrappers over the API."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from scan2cage.cage.budget import (
    AUTO_SIMPLIFY_VERTICES,
    AUTO_TOLERANCE,
    MAX_ROADMAP_VERTICES,
)
from scan2cage.cage.options import SolverOptions
from scan2cage.errors import InvalidInput, Scan2CageError

__all__ = ["main"]

DESCRIPTION = """\
scan2cage: failsafe caging formations for objects known only from noisy scans.

Given an inner bound P⁻ (space certainly occupied by the object) and an outer
bound P⁺ (everything not proven free), scan2cage reports every caging set of
point-finger formations that cages every shape P with P⁻ ⊆ P ⊆ P⁺, with the
maximal dispersion (how loose the fingers may get, in squared length units).
"""


def _whole_number(text: str, least: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"need at least {least} {what}, got {value}")
    return value


def _roadmap_limit(text: str) -> int:
    return _whole_number(text, 1, "roadmap vertex")


def _finger_count(text: str) -> int:
    """``cage --fingers``: read and checked as ``run``'s (one message for both)."""
    from scan2cage.app.config import RUN_PARAMETERS

    return _parameter_type(next(p for p in RUN_PARAMETERS if p.name == "fingers"))(text)


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0 or not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _add_cage(sub) -> None:
    p = sub.add_parser(
        "cage",
        help="caging sets of a shape family given as files",
        description="Compute every caging set for the family {P : inner ⊆ P ⊆ outer}. "
        "2D bounds are GeoJSON (Polygon, MultiPolygon, Feature, FeatureCollection) or WKT "
        "files; 3D bounds are meshes (PLY, OBJ, STL, OFF). Enclosed holes are filled (holes "
        "open at a pinch point are kept). Dispersion "
        "values are in squared input length units.",
    )
    p.add_argument("--inner", type=Path, help="P⁻: space certainly occupied (required, except "
                   "for 3D bounds with --surface surface.ply, where a missing inner.ply means "
                   "P⁻ is empty)")
    p.add_argument("--outer", type=Path, help="P⁺: space possibly occupied (default: = inner, "
                   "the shape is known exactly)")
    p.add_argument("--fingers", required=True, type=_finger_count, help="number of fingers φ ≥ 2")
    p.add_argument("--finger-radius", type=_non_negative_float, default=0.0, metavar="R",
                   help="radius of the disc (2D) or ball (3D) fingers in input units (metres): "
                   "formations "
                   "are finger centres, caged around C⁻ ⊆ P ⊕ B(R) ⊆ C⁺ (default 0: the "
                   "paper's point fingers)")
    p.add_argument("--surface", type=Path, metavar="FILE", help="the observed surface from "
                   "'bounds' (2D: surface.geojson, LineStrings with a tolerance; 3D: "
                   "surface.ply, triangles with a per-face tolerance, with that run's "
                   "inner.ply/outer.ply): with --finger-radius, barriers that fingers cannot "
                   "cross")
    _add_parameter_flags(p, ("dispersion",), defaults=True)
    p.add_argument("--ceiling", type=_positive_float, help="largest dispersion the gripper can "
                   "reach; results are exact below it and reported as '≥ D' above (faster)")
    p.add_argument("--max-opening", type=_positive_float, metavar="M", help="the same as a "
                   "length: the widest the gripper opens (for two fingers the distance between "
                   "them; see the result's opening_meaning); sets --ceiling")
    _add_parameter_flags(p, ("margin", "rel_tol"), defaults=True)
    p.add_argument("--simplify-tolerance", type=_non_negative_float, metavar="TAU",
                   help=f"2D: simplify the bounds by TAU input units, P⁻ only shrinking, P⁺ "
                   f"only growing (0: off; default: only bounds of more than "
                   f"{AUTO_SIMPLIFY_VERTICES} vertices, TAU from {AUTO_TOLERANCE[0]:g} of "
                   f"P⁺'s size doubled until they fit, at most {AUTO_TOLERANCE[1]:g}); the "
                   f"TAU used is printed")
    p.add_argument("--max-roadmap", type=_roadmap_limit, default=MAX_ROADMAP_VERTICES,
                   metavar="N", help=f"refuse, with an estimate, when the roadmap (φ-tuples "
                   f"of cells) would have more than N vertices and no --ceiling prunes it "
                   f"(default {MAX_ROADMAP_VERTICES:.0e}: hours and gigabytes)")
    _add_parameter_flags(p, ("coacd_threshold", "max_convex_hull", "max_facets"),
                         defaults=True)
    p.add_argument("--json", type=Path, help="write the result as JSON (schema "
                   "scan2cage.cage/1); '-': to standard output, instead of the summary")
    p.add_argument("--plot", type=Path, help="write a PNG (.png) of the caging sets' "
                   "representatives")
    p.add_argument("--save", type=Path, help="write a cage map (.npz) that answers queries")
    p.set_defaults(run=_run_cage)


def _add_query(sub) -> None:
    p = sub.add_parser(
        "query",
        help="maximal dispersion and caging set of one formation, from a saved cage map",
        description="Answer for one formation from a cage map written by 'cage --save'. Prints "
        "one JSON object: dispersion, max_dispersion, valid (no finger in P⁺), caging, "
        "caging_set.",
    )
    p.add_argument("map", type=Path, help="cage map (.npz) from 'scan2cage cage --save'")
    p.add_argument("--formation", required=True, help='finger positions, e.g. "x,y x,y x,y"')
    p.set_defaults(run=_run_query)


_ASSUMPTION_METAVARS = {"range_noise": "EPS", "min_thickness": "T", "min_feature_radius": "R",
                        "neighbour_gap": "G", "pose_error_translation": "M",
                        "pose_error_rotation": "RAD", "voxel_size": "V"}


def _parameter_type(param):
    """A flag's text as run parameter ``param``'s value: read, then checked as a config
    file's value is (one check for both), a usage error saying what was expected if not."""
    from scan2cage.app.config import check_setting

    def convert(text: str):
        try:
            value = param.read(text)
            check_setting(param.name, [value] if param.repeatable else value)
        except (ValueError, InvalidInput) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return value

    convert.__name__ = param.name  # argparse names it in "invalid NAME value"
    return convert


def _add_parameter_flags(p: argparse.ArgumentParser, names: Sequence[str] | None = None,
                         defaults: bool = False) -> None:
    """Flags of the run parameters ``names`` (all when None), generated from
    :data:`~scan2cage.app.config.RUN_PARAMETERS`: flag, type, choices, help, default.

    ``defaults`` False leaves unset flags None (run/batch resolve them with their sources:
    the config file, the log, then the default); True gives them the default.
    """
    from scan2cage.app.config import MESH_GROUP, RUN_PARAMETERS

    groups: dict[str, argparse._ArgumentGroup] = {}
    for param in RUN_PARAMETERS:
        if names is not None and param.name not in names:
            continue
        if param.group not in groups:
            groups[param.group] = p.add_argument_group(param.group) \
                if names is None or param.group == MESH_GROUP else p
        g = groups[param.group]
        if param.read is None:  # a switch that turns a default-on step off
            g.add_argument(param.option, dest=param.name, action="store_const", const=False,
                           default=param.default if defaults else None,
                           help=param.help_text())
            continue
        kwargs = {"choices": param.choices} if param.choices else \
            {"type": _parameter_type(param), "metavar": param.metavar}
        if param.repeatable:
            kwargs["action"] = "append"
        g.add_argument(param.option, dest=param.name, help=param.help_text(),
                       default=param.default if defaults else None, **kwargs)


def add_assumption_flags(p: argparse.ArgumentParser) -> None:
    """The sensor/shape assumptions of the bounds (all reported in bounds.json)."""
    from scan2cage.perception.assumptions import MEANINGS, SensorAssumptions

    d = SensorAssumptions()
    g = p.add_argument_group("assumptions the bounds rest on (metres, radians)")
    for name, meaning in MEANINGS.items():
        flag = "--" + name.replace("_", "-")
        default = getattr(d, name)
        if isinstance(default, bool) and default:
            g.add_argument(flag, action=argparse.BooleanOptionalAction,
                           help=f"{meaning} (default: on)")
        elif isinstance(default, bool):
            g.add_argument(flag, action="store_true", help=f"{meaning} (default: off)")
        else:
            g.add_argument(flag, type=float, default=default, metavar=_ASSUMPTION_METAVARS[name],
                           help=f"{meaning}; default {default}")


def _bounds_config(args: argparse.Namespace):
    """The parameters of ``bounds``, resolved exactly as ``run`` resolves them: the flags,
    then the log's declared values (assumptions, a synthetic log's table height as the
    z-cut), then the defaults (``app.config.resolve_config``); and the log's facts, probed
    once."""
    from scan2cage.app.config import ASSUMPTION_NAMES, resolve_config, settings_from
    from scan2cage.app.probe import probe_log

    settings = settings_from({name: getattr(args, name) for name in (
        "roi", "fixed_frame", "topics", "z_cut", "max_range", "max_tf_gap", "scene_object",
        *ASSUMPTION_NAMES)})
    facts, _ = probe_log(args.log, settings)
    return resolve_config(settings, facts), facts


_LOG_HELP = ("the recording: MCAP (.mcap), rosbag2 (.db3, or the bag's folder) or ROS 1 "
             "(.bag)")
def _add_progress(p: argparse.ArgumentParser) -> None:
    from scan2cage.app.progress import PROGRESS_HELP, PROGRESS_MODES

    p.add_argument("--progress", choices=PROGRESS_MODES, default="auto", help=PROGRESS_HELP)


def _progress(args: argparse.Namespace) -> str:
    """The progress mode of this command: ``--progress``, ``auto`` resolved
    (:func:`~scan2cage.app.progress.progress_mode`)."""
    from scan2cage.app.progress import progress_mode

    return progress_mode(args.progress, sys.stderr.isatty(), getattr(args, "program", False))


def _add_bounds(sub) -> None:
    p = sub.add_parser(
        "bounds",
        help="sound inner/outer bounds of the object seen in a recorded log",
        description="Read a recorded log (MCAP, ROS 1 or ROS 2: LaserScan → 2D; PointCloud2 or "
        "depth Image with CameraInfo → 3D; a log of colour Image/CompressedImage with "
        "CameraInfo only → 3D by pycolmap reconstruction with the TF poses held fixed; poses "
        "from /tf and /tf_static) and write P⁻ "
        "(certainly object) and P⁺ (not proven free) inside the region of interest: "
        "inner/outer.geojson (2D) or inner/outer.ply (3D), bounds.json (assumptions, "
        "measures, messages used and skipped), bounds.png and scene.mcap (the bounds, the "
        "unknown space and the observed surface with the log's /tf, to open beside the log "
        "in Foxglove). Nothing is written on failure.",
    )
    p.add_argument("log", type=Path, help=_LOG_HELP)
    p.add_argument("-o", "--output", required=True, type=Path, help="output directory; "
                   "replaced when it is empty or an earlier 'bounds' output, else refused")
    p.add_argument("--force", action="store_true", help="replace OUT even when it is not an "
                   "earlier output of this command (a file, a folder of other files)")
    # unset flags stay None: the log's declared values come next, then the defaults, as
    # for `run`
    _add_parameter_flags(p, ("roi", "fixed_frame", "topics", "z_cut", "max_range",
                             "max_tf_gap", "scene_object"))
    add_assumption_flags(p)
    _add_progress(p)
    from scan2cage.app.config import ASSUMPTION_NAMES

    p.set_defaults(run=_run_bounds, **dict.fromkeys(ASSUMPTION_NAMES))


#: What ``bounds`` does, as its progress lines name it.
_BOUNDS_STAGES = ("ingest", "bounds", "write")


def _run_bounds(args: argparse.Namespace) -> int:
    from scan2cage.app.edge import library_threads
    from scan2cage.app.progress import StageProgress
    from scan2cage.bounds_any import bounds_from_log
    from scan2cage.output import prepare_output_dir
    from scan2cage.report.bounds_files import write_bounds
    from scan2cage.report.scene_mcap import bounds_scene_doc, write_scene_mcap

    out = prepare_output_dir(args.output, "bounds", force=args.force)
    mode = _progress(args)  # a bar: the messages read; lines: the stages
    stages = StageProgress("bounds", _BOUNDS_STAGES, mode if mode == "lines" else "none")
    stages.start("ingest")
    cfg, facts = _bounds_config(args)
    stages.start("bounds")
    bounds = bounds_from_log(args.log, cfg.fixed_frame, cfg.roi, cfg.assumptions,
                             topics=cfg.topics, max_range=cfg.max_range,
                             max_tf_gap=cfg.max_tf_gap,
                             z_cut=cfg.z_cut if facts.dimension == 3 else None,
                             progress=mode == "bar", scene_object=cfg.scene_object,
                             kind=facts.kind, threads=library_threads())
    stages.start("write")
    write_bounds(bounds, out, extra=lambda folder: write_scene_mcap(
        folder / "scene.mcap", bounds_scene_doc(bounds, args.log), folder, bounds))
    stages.close()
    ingest = bounds.stats.get("ingest", {})
    skipped = ingest.get("messages_skipped_total", 0)
    kind = "multi-view " if bounds.stats.get("data_kind") == "colour" else ""
    print(f"{bounds.dimension}D {kind}bounds of {args.log} written to {args.output}/ "
          f"({ingest.get('messages_used_total', '?')} messages used, {skipped} skipped)")
    for reason, count in sorted(ingest.get("messages_skipped", {}).items()):
        print(f"  skipped {count}: {reason}")
    for name, file in json.loads((out / "bounds.json").read_text())["files"].items():
        if file is None:
            print(f"  warning: {'P⁻' if name == 'inner' else 'P⁺'} is empty: no {name}.ply "
                  f"written", file=sys.stderr)
    for warning in ingest.get("warnings", []):
        print(f"  warning: {warning}", file=sys.stderr)
    if ingest.get("damage"):
        print(f"  warning: the log is damaged: {ingest['damage']}", file=sys.stderr)
    return 0


def _run_cage(args: argparse.Namespace) -> int:
    from scan2cage.api import cage, check_roadmap, fewest_cells, load_family
    from scan2cage.cage.dispersion import make_dispersion
    from scan2cage.output import (
        cage_json,
        json_writer,
        prepare_output_file,
        save_cagemap,
        write_files,
    )

    dispersion = make_dispersion(args.dispersion, args.fingers)
    ceiling = args.ceiling
    if args.max_opening is not None:
        if ceiling is not None:
            raise InvalidInput("give --ceiling or --max-opening, not both")
        ceiling = args.max_opening ** 2 * dispersion.opening(1.0) ** -2
    to_stdout = args.json is not None and str(args.json) == "-"
    targets = {"--json": None if to_stdout else args.json, "--save": args.save,
               "--plot": args.plot}
    given = [Path(os.path.abspath(t)) for t in targets.values() if t is not None]
    if len(set(given)) < len(given):
        raise InvalidInput("--json, --save and --plot name the same file; give each its own")
    for flag, target in targets.items():  # before the computation, which may take minutes
        if target is not None:
            prepare_output_file(target, flag, (".png",) if flag == "--plot" else ())

    def refuse_early(inner) -> None:  # a roadmap too large, before the convex pieces
        check_roadmap(fewest_cells(inner), args.fingers, dispersion.symmetric, ceiling,
                      args.max_roadmap, at_least=True)

    if args.inner is None and not (args.surface and args.surface.suffix.lower() == ".ply"):
        raise InvalidInput("--inner is required (it may be left out only for 3D bounds with "
                           "--surface surface.ply: P⁻ empty)")
    family = load_family(args.inner, args.outer, finger_radius=args.finger_radius,
                         surface=args.surface, simplify_tolerance=args.simplify_tolerance,
                         inspect=refuse_early,
                         threshold=args.coacd_threshold, max_convex_hull=args.max_convex_hull,
                         max_facets=args.max_facets)
    simplified = family.notes.get("bounds_simplified")
    if simplified is not None:  # said now: the solve may take a while
        _say(f"{_simplified_line(simplified)}; solving")
    result = cage(family, args.fingers, args.dispersion, ceiling,
                  SolverOptions(rel_tol=args.rel_tol), margin=args.margin,
                  max_roadmap=args.max_roadmap, progress=_say)
    inputs = {"inner": str(args.inner) if args.inner else None,
              "outer": str(args.outer or args.inner),
              "surface": str(args.surface) if args.surface else None,
              "finger_radius": args.finger_radius}
    writers = {}
    if args.json:
        doc = cage_json(result, inputs)
        doc["family"] = {"inner_pieces": len(family.inner), "outer_pieces": len(family.outer),
                         **family.notes}
        if not to_stdout:
            writers[args.json] = json_writer(doc)
    if args.save:
        writers[args.save] = lambda path: save_cagemap(result, path)
    if args.plot:
        writers[args.plot] = lambda path: _plot(path, family, result, args)
    write_files(writers)
    if to_stdout:  # the JSON alone on standard output, the summary on stderr
        print(json.dumps(doc, indent=2, allow_nan=False))
    summary = sys.stderr if to_stdout else sys.stdout
    _summary(result, summary)
    if simplified is not None:
        print(_simplified_line(simplified), file=summary)
    if "inner" in family.notes and "outer" in family.notes:  # a simplified mesh family
        lost, gained = family.notes["inner"], family.notes["outer"]
        print(f"simplified into {lost['pieces']} P⁻ / {gained['pieces']} P⁺ convex pieces: "
              f"P⁻ gave up {100 * lost['fraction_lost']:.1f} % of its volume (largest gap "
              f"between neighbouring P⁻ pieces inside the mesh: {lost['largest_gap']:.3g} input "
              f"units), P⁺ gained {100 * gained['fraction_gained']:.1f} %", file=summary)
    return 0


def _say(line: str) -> None:
    """A progress line of a long command on stderr."""
    print(f"scan2cage: {line}", file=sys.stderr, flush=True)


def _simplified_line(notes: dict) -> str:
    """What the sound 2D simplification did, with its tolerance (the flag that sets it)."""
    how = "automatically, " if notes["automatic"] else ""
    return (f"bounds simplified ({how}--simplify-tolerance {notes['tolerance_m']:.3g}; P⁻ "
            f"only shrank, P⁺ only grew): P⁻ {notes['inner_vertices'][0]} → "
            f"{notes['inner_vertices'][1]} vertices, P⁺ {notes['outer_vertices'][0]} → "
            f"{notes['outer_vertices'][1]}" + "".join(f"; {n}" for n in notes["notes"]))


def _plot(path: Path, family, result, args: argparse.Namespace) -> None:
    if family.dimension == 2:
        from scan2cage.report.plot_planar import plot_caging_sets

        plot_caging_sets(path, family.inner_shape, family.outer_shape, result.caging_sets,
                         title=f"{args.fingers} fingers, {args.dispersion} dispersion: "
                         f"{len(result.caging_sets)} caging sets")
    else:
        from scan2cage.report.plot_spatial import plot_caging_sets_3d

        plot_caging_sets_3d(path, family, result.caging_sets,
                            title=f"{args.fingers} fingers: {len(result.caging_sets)} caging sets")


def _summary(result, stream=None) -> None:
    s = result.stats
    stream = stream or sys.stdout
    print(f"{len(result.caging_sets)} caging sets for {result.fingers} fingers "
          f"({result.dispersion.name} dispersion, squared input units; counted "
          f"{'up to relabelling fingers' if result.symmetric else 'per finger labelling'})",
          file=stream)
    for cs in result.caging_sets[:10]:
        ge = "≥ " if cs.at_least else ""
        print(f"  set {cs.id}: max dispersion {ge}{cs.max_dispersion:.6g}, "
              f"least {cs.min_dispersion:.6g}, margin {cs.margin:.6g}", file=stream)
    if len(result.caging_sets) > 10:
        print(f"  ... {len(result.caging_sets) - 10} more", file=stream)
    print(f"{s['cells']} cells, {s['vertices']} vertices, {s['edges_solved']} of "
          f"{s['edges_total']} edges solved, {s['qp_solved']} QPs, {s['total_s']:.2f} s",
          file=stream)


def parse_formation(text: str, dimension: int | None = None) -> np.ndarray:
    """ "x,y x,y ..." → (φ, η) array; InvalidInput with the offending token otherwise."""
    points = []
    for token in text.split():
        try:
            points.append([float(v) for v in token.split(",")])
        except ValueError as exc:
            raise InvalidInput(f"formation point {token!r} is not comma-separated numbers") \
                from exc
    if not points:
        raise InvalidInput("the formation is empty; expected points like \"x,y x,y\"")
    sizes = {len(p) for p in points}
    if len(sizes) != 1 or (dimension is not None and sizes != {dimension}):
        raise InvalidInput(f"formation points must all have {dimension or 'the same number of'} "
                           f"coordinates, got {sorted(sizes)}")
    return np.array(points)


def _run_query(args: argparse.Namespace) -> int:
    from scan2cage.output import load_cagemap

    cm = load_cagemap(args.map)
    x = parse_formation(args.formation, cm.dimension)
    print(json.dumps(cm.query(x).to_dict()))
    return 0


def _add_run_parameters(p: argparse.ArgumentParser) -> None:
    """The parameters of one object's pipeline (run, batch); unset flags fall back to the
    config file, then the log's metadata, then defaults — each value's source is recorded."""
    from scan2cage.app.config import ASSUMPTION_NAMES, RUN_DEFAULTS

    p.add_argument("--config", type=Path, metavar="FILE.toml", help="parameters from a TOML "
                   "file: run parameters at the top level (names as the flags, with _), the "
                   "assumptions in an [assumptions] table; flags win")
    _add_parameter_flags(p)
    add_assumption_flags(p)
    p.set_defaults(**{name: None for name in (*RUN_DEFAULTS, *ASSUMPTION_NAMES)})


def _settings(args: argparse.Namespace) -> dict:
    from scan2cage.app.config import (
        ASSUMPTION_NAMES,
        RUN_DEFAULTS,
        load_config_file,
        settings_from,
    )

    flags = {name: getattr(args, name) for name in (*RUN_DEFAULTS, *ASSUMPTION_NAMES)}
    return settings_from(flags, load_config_file(args.config) if args.config else None)


def _add_run(sub) -> None:
    p = sub.add_parser(
        "run",
        help="one log → bounds, caging sets, soundness audit and an HTML report",
        description="Run the whole pipeline on one recording: ingest → bounds → (3D: slice) → "
        "simplify → cage the family and P⁻ alone → audit against the ground truth of a "
        "synthetic log → report. Writes OUT/report.html, OUT/result.json (every parameter "
        "and assumption with its source), PNGs, the bounds, the family and the cage map "
        "(cagemap.npz, for 'scan2cage query'), and scene.mcap (bounds and formations for "
        "Foxglove; each formation also as a ROS 2 PoseArray). OUT is replaced only when "
        "all is written. "
        "Exit status: 0 ok, 2 the log could not be processed, 3 the soundness audit failed.",
    )
    p.add_argument("log", type=Path, help=_LOG_HELP)
    p.add_argument("-o", "--output", required=True, type=Path, help="output directory; "
                   "replaced when it is empty or an earlier 'run' output, else refused; a "
                   "failure does not replace an earlier result: it goes to OUT.failed/")
    p.add_argument("--force", action="store_true", help="replace OUT even when it is not an "
                   "earlier output of this command (a file, a folder of "
                   "other files), and replace an earlier result by a failure")
    _add_run_parameters(p)
    _add_progress(p)
    p.set_defaults(run=_run_run)


def _run_run(args: argparse.Namespace) -> int:
    from scan2cage.app.edge import library_threads
    from scan2cage.app.fingerprint import stored_fingerprint
    from scan2cage.app.pipeline import run_object
    from scan2cage.output import prepare_output_dir

    out = prepare_output_dir(args.output, "run", force=args.force)
    stored = None if args.force else stored_fingerprint(out / "result.json")
    failure_dir = None
    if stored is not None and stored["status"] != "failed":  # keep an earlier result
        failure_dir = prepare_output_dir(out.with_name(out.name + ".failed"), "run")
    settings = _settings(args)
    result = run_object(args.log, out, settings, progress=_progress(args),
                        failure_dir=failure_dir, threads=library_threads())
    if result.status == "failed":
        err = result.error
        print(f"scan2cage run: error: {err.message}", file=sys.stderr)
        if not err.expected:
            print(err.traceback, file=sys.stderr)
        if failure_dir is not None:
            print(f"{args.output}: the earlier result there is kept (--force replaces it)",
                  file=sys.stderr)
        where = Path(args.output).with_name(out.name + ".failed") if failure_dir \
            else args.output
        print(f"failure report: {where / 'report.html'}", file=sys.stderr)
        return 2
    space = result.caging_space
    where = f"slice z = {space.z_m:.4g} m" if space.path == "slice" else space.path
    print(f"{result.object}: {result.cage.family.count} caging sets for the family "
          f"({result.cage.inner.count} for P⁻ alone), caged in {where}, "
          f"{result.run_time_s:.1f} s")
    for w in result.warnings:
        print(f"  warning ({w.stage}): {w.message}", file=sys.stderr)
    audit = result.audit
    if audit is not None:
        from scan2cage.report.verdict import audit_verdict

        found = ("the truth not caged: no claim to check" if audit.true_sets is None else
                 f"{audit.true_sets_found} of {audit.true_sets} true caging sets found")
        print(f"soundness audit: {audit_verdict(audit.to_dict())} "
              f"({audit.formations_checked} formations checked, {found})")
    print(f"report: {args.output / 'report.html'}")
    if result.status == "audit_failed":
        from scan2cage.report.verdict import failure_summary

        print(f"scan2cage run: {failure_summary(audit.to_dict())} (see the report)",
              file=sys.stderr)
        return 3
    return 0


def _add_batch(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="every log in a folder tree, in parallel, resumable; then the dataset report",
        description="Run the pipeline on every *.mcap, *.db3 and *.bag under DIR, one folder "
        "per object in "
        "OUT/objects/ (a 3D log that records no region of interest: one per object on its "
        "support plane, LOG__object1 … LOG__objectK), in parallel processes (--jobs) or on "
        "a Dask cluster "
        "(--dask-scheduler; its workers must see the same files). Up-to-date results (same "
        "input bytes, parameters and scan2cage version) are kept; a failing log becomes a "
        "failure row; an interrupted batch leaves no half-written result and resumes where "
        "it stopped. Ends with OUT/index.html. Exit status: 0 all ok, 1 some log failed, "
        "3 some soundness audit failed.",
    )
    p.add_argument("folder", type=Path, metavar="DIR", help="folder searched for "
                   "*.mcap, *.db3 and *.bag logs")
    p.add_argument("-o", "--output", required=True, type=Path, help="output directory: "
                   "new, empty or an earlier 'batch' output (its up-to-date results are kept), "
                   "else refused")
    p.add_argument("--force", action="store_true", help="write into OUT even when it holds "
                   "other files (those named like the batch's outputs are overwritten)")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="parallel processes, "
                   "each on one thread, the longest logs first (default 1: one process "
                   "whose libraries use every core)")
    p.add_argument("--dask-scheduler", metavar="ADDRESS", help="run on this dask.distributed "
                   "scheduler (e.g. tcp://host:8786) instead of local processes")
    _add_run_parameters(p)
    _add_progress(p)
    p.set_defaults(run=_run_batch)


def _run_batch(args: argparse.Namespace) -> int:
    from scan2cage.app.batch import print_summary, run_batch

    mode = _progress(args) if args.progress != "auto" else \
        "bar" if sys.stderr.isatty() else "lines"  # a batch's lines: one per finished log
    summary = run_batch(args.folder, args.output, _settings(args), jobs=args.jobs,
                        dask_scheduler=args.dask_scheduler, progress=mode == "bar",
                        lines=mode == "lines", force=args.force)
    print_summary(summary)
    return summary.exit_code


def _add_report(sub) -> None:
    p = sub.add_parser(
        "report",
        help="the dataset page OUT/index.html (+ summary.csv, summary.json) of a batch",
        description="Rebuild the dataset report from OUT/objects/*/result.json: a sortable "
        "table of every object, failure rows with their errors, summary plots, links to "
        "every object page. Static files: open OUT/index.html from disk.",
    )
    p.add_argument("output", type=Path, metavar="OUT", help="a batch's output directory")
    p.set_defaults(run=_run_report)


def _run_report(args: argparse.Namespace) -> int:
    from scan2cage.output import is_output_of
    from scan2cage.report.dataset_report import write_dataset_report

    if not (args.output / "objects").is_dir():
        if (args.output / "result.json").is_file() and is_output_of(args.output, "run"):
            raise InvalidInput(f"{args.output}: the output of 'scan2cage run', whose page is "
                               f"{args.output / 'report.html'}; 'report' rebuilds the dataset "
                               f"page of a 'batch' output (OUT/objects/*/result.json)")
        raise InvalidInput(f"{args.output}: no objects/ folder; expected the output of "
                           f"'scan2cage batch'")
    print(f"dataset report: {write_dataset_report(args.output)}")
    return 0


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked (it costs start-up time)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from scan2cage.app.fingerprint import scan2cage_version

        print(f"{parser.prog} {scan2cage_version()}")
        parser.exit()


def _add_info(sub) -> None:
    p = sub.add_parser(
        "info",
        help="what a log holds: topics, TF tree, sensors, extent of the returns",
        description="Describe a recorded log: topics with types and counts, the time span, "
        "frames and the TF tree, the sensors' range limits, and the extent of the returns in "
        "the fixed frame with a suggested --roi (the returns' box plus a margin) and "
        "--neighbour-gap (from the spacing of neighbouring returns) for 'bounds' and 'run'.",
    )
    p.add_argument("log", type=Path, help="the recording")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--fixed-frame", help="frame of the extent (default: as for 'bounds')")
    p.add_argument("--topic", action="append", dest="topics", metavar="TOPIC",
                   help="range topic to measure (repeatable; default: as for 'bounds')")
    _add_parameter_flags(p, ("max_range",), defaults=True)
    p.set_defaults(run=_run_info)


def _run_info(args: argparse.Namespace) -> int:
    from scan2cage.app.info import format_info, log_info

    doc = log_info(args.log, args.fixed_frame, args.topics, args.max_range)
    print(json.dumps(doc, indent=2) if args.json else format_info(doc))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scan2cage", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_bounds(sub)
    _add_cage(sub)
    _add_query(sub)
    _add_run(sub)
    _add_batch(sub)
    _add_report(sub)
    _add_info(sub)
    return parser


#: Options whose value is a list of numbers that may start with a minus sign
_NUMBER_LIST_OPTIONS = ("--roi", "--formation")


def _join_number_lists(argv: Sequence[str]) -> list[str]:
    """``--roi -0.2,...`` as ``--roi=-0.2,...``: argparse takes a value starting with '-'
    for an option unless it is a single number."""
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in _NUMBER_LIST_OPTIONS:
            value = next(it, None)
            if value is not None and value.startswith("-") and value[1:2] in ".0123456789":
                out.append(f"{arg}={value}")
                continue
            out.append(arg)
            if value is not None:
                out.append(value)
            continue
        out.append(arg)
    return out


#: Commands that run compiled (numba) kernels: they say when those are compiled
_COMPILING_COMMANDS = ("bounds", "cage", "run", "batch")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run one command; errors become one line on stderr and a non-zero exit."""
    args = build_parser().parse_args(_join_number_lists(sys.argv[1:] if argv is None else argv))
    from scan2cage.kernel_cache import quiet_numba_threading

    quiet_numba_threading()
    if args.command in _COMPILING_COMMANDS:  # those that may reconstruct with pycolmap
        from scan2cage.app.edge import quiet_library_logs

        quiet_library_logs()
    if argv is None and args.command in _COMPILING_COMMANDS:  # the program, not a caller's test
        from scan2cage.kernel_cache import announce_compiling

        announce_compiling(f"scan2cage {args.command}")
    args.program = argv is None  # progress lines are the program's, not a Python caller's
    try:
        return args.run(args)
    except Scan2CageError as exc:
        print(f"scan2cage {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"scan2cage {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

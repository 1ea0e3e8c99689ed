"""The ``scan2cage`` command line: thin wrappers over the API."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from scan2cage.errors import InvalidInput, Scan2CageError

__all__ = ["main"]

DESCRIPTION = """\
scan2cage: failsafe caging formations for objects known only from noisy scans.

Given an inner bound P⁻ (space certainly occupied by the object) and an outer
bound P⁺ (everything not proven free), scan2cage reports every caging set of
point-finger formations that cages every shape P with P⁻ ⊆ P ⊆ P⁺, with the
maximal dispersion (how loose the fingers may get, in squared length units).
"""


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"need at least 2 fingers, got {value}")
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
        "files; 3D bounds are meshes (PLY, OBJ, STL, OFF). Holes are filled. Dispersion "
        "values are in squared input length units.",
    )
    p.add_argument("--inner", required=True, type=Path, help="P⁻: space certainly occupied")
    p.add_argument("--outer", type=Path, help="P⁺: space possibly occupied (default: = inner, "
                   "the shape is known exactly)")
    p.add_argument("--fingers", required=True, type=_positive_int, help="number of point "
                   "fingers φ ≥ 2")
    p.add_argument("--dispersion", choices=("pairwise", "ring"), default="pairwise",
                   help="pairwise: sum of squared distances of all finger pairs (the paper's, "
                   "default); ring: neighbours on a cycle only (solved with OSQP)")
    p.add_argument("--ceiling", type=_positive_float, help="largest dispersion the gripper can "
                   "reach; results are exact below it and reported as '≥ D' above (faster)")
    p.add_argument("--margin", type=_positive_float, default=0.15, help="box margin around P⁺ "
                   "as a fraction of its size (any positive value gives the same answer)")
    p.add_argument("--rel-tol", type=_positive_float, default=1e-9, help="decisions d < d* are "
                   "taken as d < d* − rel_tol·scale² (default 1e-9)")
    p.add_argument("--json", type=Path, help="write the result as JSON (schema scan2cage.cage/1)")
    p.add_argument("--plot", type=Path, help="write a PNG of the caging sets' representatives")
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


def _run_cage(args: argparse.Namespace) -> int:
    from scan2cage.api import cage, load_family
    from scan2cage.cage.solver import SolverOptions
    from scan2cage.output import cage_json, json_writer, save_cagemap, write_files

    family = load_family(args.inner, args.outer)
    result = cage(family, args.fingers, args.dispersion, args.ceiling,
                  SolverOptions(rel_tol=args.rel_tol), margin=args.margin)
    inputs = {"inner": str(args.inner), "outer": str(args.outer or args.inner)}
    writers = {}
    if args.json:
        writers[args.json] = json_writer(cage_json(result, inputs))
    if args.save:
        writers[args.save] = lambda path: save_cagemap(result, path)
    if args.plot:
        writers[args.plot] = lambda path: _plot(path, family, result, args)
    write_files(writers)
    _summary(result)
    return 0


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


def _summary(result) -> None:
    s = result.stats
    print(f"{len(result.caging_sets)} caging sets for {result.fingers} fingers "
          f"({result.dispersion.name} dispersion, squared input units; counted "
          f"{'up to relabelling fingers' if result.symmetric else 'per finger labelling'})")
    for cs in result.caging_sets[:10]:
        ge = "≥ " if cs.at_least else ""
        print(f"  set {cs.id}: max dispersion {ge}{cs.max_dispersion:.6g}, "
              f"least {cs.min_dispersion:.6g}, margin {cs.margin:.6g}")
    if len(result.caging_sets) > 10:
        print(f"  ... {len(result.caging_sets) - 10} more")
    print(f"{s['cells']} cells, {s['vertices']} vertices, {s['edges_solved']} of "
          f"{s['edges_total']} edges solved, {s['qp_solved']} QPs, {s['total_s']:.2f} s")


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scan2cage", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_cage(sub)
    _add_query(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run one command; errors become one line on stderr and a non-zero exit."""
    args = build_parser().parse_args(argv)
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

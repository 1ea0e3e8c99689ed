"""Writing results: atomic files (nothing half-written on failure) and the cage map (.npz)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import tempfile
import tokenize
import zipfile
import zlib
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from scan2cage.cage.cagemap import CageMap, CagingSet
from scan2cage.cage.dispersion import Dispersion
from scan2cage.errors import InvalidInput

__all__ = ["CAGE_SCHEMA", "MARKER", "add_formations", "cage_json", "caging_set_formation",
           "caging_set_records", "commit_dir",
           "is_output_of", "json_default", "json_writer", "load_cagemap", "make_temp_dir",
           "prepare_output_dir", "prepare_output_file",
           "prepare_output_root", "save_cagemap", "temp_prefix",
           "write_error", "write_files"]

CAGE_SCHEMA = "scan2cage.cage/1"
MAP_SCHEMA = "scan2cage.cagemap/2"  # /2: with a checksum and the scene scale


#: The file that marks a folder as written by a scan2cage command (its text: the command).
MARKER = ".scan2cage"
#: What an older output (written before the marker) holds: command → (file, key, value prefix).
_LEGACY = {"run": ("result.json", "schema", "scan2cage.result/"),
           "bounds": ("bounds.json", "format", "scan2cage.bounds"),
           "batch": ("summary.json", "schema", "scan2cage.dataset/")}
_NAME_KEEP = 100  # bytes of a target's name kept in its temporaries' names


def write_error(path: Path, exc: OSError) -> InvalidInput:
    """An OSError while writing ``path`` as one line naming it (e.g. no space left on it)."""
    return InvalidInput(f"{path}: cannot write it ({exc.strerror or exc})")


def temp_prefix(name: str, what: str = "tmp") -> str:
    """The prefix of a temporary sibling of ``name``: short enough for any legal name."""
    short = name.encode()[:_NAME_KEEP].decode(errors="ignore")
    return f".{short}.{what}-"


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _check_names(target: Path) -> None:
    """Refuse a path with a name longer than its file system allows (before it is used:
    ``Path.exists`` itself raises on one)."""
    existing = target.parent
    while not os.path.exists(existing):
        existing = existing.parent
    longest = max(target.relative_to(existing).parts, key=lambda part: len(part.encode()))
    if len(longest.encode()) > _name_max(existing):
        raise InvalidInput(f"{target}: the name {longest[:20]}… is {len(longest.encode())} "
                           f"bytes, longer than the {_name_max(existing)} this file system "
                           f"allows")


def _check_place(target: Path) -> None:
    """Refuse, before any computation, a target that cannot be written: its name is too long,
    a parent is a file, or its folder cannot be created or written to (read-only, /proc, …).
    Creates the missing parent folders (as writing would)."""
    _check_names(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=".scan2cage-probe-", dir=target.parent)
        os.rmdir(probe)
    except OSError as exc:
        where = exc.filename or target.parent
        raise InvalidInput(f"{target}: cannot write there ({where}: "
                           f"{exc.strerror or exc})") from exc


def is_output_of(folder: Path, command: str) -> bool:
    """Whether ``folder`` is empty or a scan2cage ``command`` output (its marker, or the
    document an older version wrote): the only folders a command may replace."""
    if not any(folder.iterdir()):
        return True
    try:
        if (folder / MARKER).read_text().strip() == command:
            return True
    except (OSError, UnicodeDecodeError):
        pass
    if command not in _LEGACY:
        return False
    file, key, prefix = _LEGACY[command]
    try:
        value = json.loads((folder / file).read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(value, str) and value.startswith(prefix)


def prepare_output_dir(out: str | os.PathLike[str], command: str, *,
                       force: bool = False) -> Path:
    """Check the output folder of ``command`` before the computation; its absolute path.

    A folder is replaced only when it is empty or an output of the same command (see
    :func:`is_output_of`); otherwise — a file, or a folder of the user's own files — it
    is refused unless ``force``. The current folder (or one holding it) is never replaced.
    """
    out = Path(os.path.abspath(out))
    _check_names(out)
    cwd = Path.cwd()
    if out == cwd or out in cwd.parents:
        raise InvalidInput(f"{out}: the output folder is the current folder or holds it; "
                           f"give a new folder (it is replaced as a whole)")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        if not force:
            raise InvalidInput(f"{out}: exists and is not a folder; give a folder for the "
                               f"output, or pass --force to replace it")
    elif out.is_dir() and not force and not is_output_of(out, command):
        entries = sorted(p.name for p in out.iterdir())
        raise InvalidInput(f"{out}: holds files that are not a scan2cage {command} output "
                           f"({len(entries)} entries, e.g. {entries[0]!r}) and would be "
                           f"deleted; give a new or empty folder, or pass --force to replace it")
    _check_place(out)
    return out


def prepare_output_root(out: str | os.PathLike[str], command: str = "batch", *,
                        force: bool = False) -> Path:
    """Check, before the computation, a folder a command adds its files to (``batch``):
    not a file, writable, and missing, empty or an earlier output of ``command`` (see
    :func:`is_output_of`; an interrupted older batch left its ``.locks/``) unless ``force``
    — its files would be overwritten. Created if missing, marked as ``command``'s output.
    Its absolute path."""
    out = Path(os.path.abspath(out))
    _check_names(out / "objects")
    if out.exists() and not out.is_dir():
        raise InvalidInput(f"{out}: exists and is not a folder; give a folder for the output")
    if out.is_dir() and not force and not (is_output_of(out, command)
                                           or (out / ".locks").is_dir()):
        entries = sorted(p.name for p in out.iterdir())
        raise InvalidInput(f"{out}: holds files that are not a scan2cage {command} output "
                           f"({len(entries)} entries, e.g. {entries[0]!r}), which it could "
                           f"overwrite; give a new or empty folder, or pass --force to write "
                           f"into it")
    _check_place(out / "objects")
    marker = out / MARKER
    if not marker.is_file():
        try:
            marker.write_text(command + "\n")
        except OSError as exc:
            raise write_error(marker, exc) from exc
    return out


def prepare_output_file(path: str | os.PathLike[str], what: str,
                        suffixes: tuple[str, ...] = ()) -> Path:
    """Check an output file before the computation: not a folder, the expected suffix
    (``suffixes``, lower case, if given), a name and folder it can be written with."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise InvalidInput(f"{path}: {what} must be a {' or '.join(suffixes)} file "
                           f"(got {path.suffix or 'no extension'})")
    _check_names(Path(os.path.abspath(path)))
    if path.is_dir():
        raise InvalidInput(f"{path}: is a folder; {what} needs a file name")
    _check_place(path)
    return path


def write_files(writers: dict[Path, Callable[[Path], None]]) -> None:
    """Run each writer on a temporary path next to its target, then move all into place.

    All targets land together or not at all: if a writer or a move fails, every target
    keeps its previous content (or stays absent) and the temporaries are removed. An
    OSError (a full disk, a read-only folder) becomes InvalidInput naming the file.
    """
    temps: dict[Path, Path] = {}
    backups: dict[Path, Path] = {}
    placed: list[Path] = []
    with ExitStack() as cleanup:
        for target, write in writers.items():
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=temp_prefix(target.name),
                                           suffix=target.suffix, dir=target.parent)
                os.close(fd)
                tmp_path = Path(tmp)
                cleanup.callback(tmp_path.unlink, missing_ok=True)
                tmp_path.chmod(0o666 & ~_umask())  # as open() would, not mkstemp's 0600
                write(tmp_path)
            except OSError as exc:
                raise write_error(target, exc) from exc
            temps[target] = tmp_path
        try:
            for target, tmp_path in temps.items():
                if target.exists() or target.is_symlink():
                    fd, bak = tempfile.mkstemp(prefix=temp_prefix(target.name, "old"),
                                               dir=target.parent)
                    os.close(fd)
                    try:
                        os.replace(target, bak)
                    except OSError:
                        os.unlink(bak)
                        raise
                    backups[target] = Path(bak)
                os.replace(tmp_path, target)
                placed.append(target)
        except OSError as exc:
            for done in placed:
                done.unlink(missing_ok=True)
            for done, bak in backups.items():
                os.replace(bak, done)
            raise write_error(target, exc) from exc
        for bak in backups.values():
            bak.unlink(missing_ok=True)


def json_writer(obj: Any) -> Callable[[Path], None]:
    """A writer for ``write_files`` that dumps ``obj`` as indented JSON."""
    def write(path: Path) -> None:
        path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    return write


def _umask() -> int:
    """The process's umask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def make_temp_dir(out: Path) -> Path:
    """A new temporary sibling folder of ``out`` (with the user's umask, not mkdtemp's 0700:
    it becomes the output folder)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(out.name), dir=out.parent))
        tmp.chmod(0o777 & ~_umask())
    except OSError as exc:
        raise write_error(out, exc) from exc
    return tmp


def commit_dir(tmp: Path, out: Path, command: str) -> None:
    """Mark the finished folder ``tmp`` as ``command``'s output and move it to ``out``,
    replacing an older one only at the end (callers check ``out`` first:
    :func:`prepare_output_dir`)."""
    try:
        (tmp / MARKER).write_text(command + "\n")
        if out.exists() or out.is_symlink():
            old = Path(tempfile.mkdtemp(prefix=temp_prefix(out.name, "old"), dir=out.parent))
            os.replace(out, old / out.name)
            try:
                os.replace(tmp, out)
            except OSError:
                os.replace(old / out.name, out)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except OSError as exc:
        raise write_error(out, exc) from exc


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars and arrays, paths and bytes (by size)."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, bytes):
        return f"<{len(obj)} bytes>"
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def _finite(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def _clearance(outer: Any, points: np.ndarray) -> float:
    """The least distance from ``points`` to ``outer``: a planar shapely geometry, or the 3D
    family's outer pieces (ConvexPolytopes; 0 for a point inside one)."""
    import shapely

    if points.shape[1] == 2:
        return float(shapely.distance(outer, shapely.points(points)).min())
    import trimesh

    least = np.inf
    for piece in outer:
        if piece.contains(points).any():
            return 0.0
        tris = trimesh.convex.convex_hull(piece.vertices).triangles
        for p in points:
            near = trimesh.triangles.closest_point(tris, np.repeat(p[None], len(tris), axis=0))
            least = min(least, float(np.linalg.norm(near - p, axis=1).min()))
    return least


def caging_set_records(cm: CageMap, outer: Any = None) -> list[dict[str, Any]]:
    """Each caging set as JSON: its dispersions also as openings (input length units), and
    a formation strictly inside it (:func:`~scan2cage.cage.interior.interior_formation`).

    ``outer`` (C⁺ / P⁺: a planar geometry, or in 3D the family's outer convex pieces) adds
    each inside formation's clearance: the least distance from a finger centre to it, which
    every finger's surface keeps from every shape of the family.
    """
    from scan2cage.cage.interior import interior_formation

    out = []
    for s in cm.caging_sets:
        rec = s.to_dict()
        rec["max_opening"] = cm.dispersion.opening(s.max_dispersion)
        rec["min_opening"] = cm.dispersion.opening(s.min_dispersion)
        inside = interior_formation(cm, s)
        rec["inside_formation"] = inside.tolist() if inside is not None else None
        rec["clearance"] = (_clearance(outer, inside)
                            if inside is not None and outer is not None else None)
        out.append(rec)
    return out


def caging_set_formation(cs: dict[str, Any], doc: dict[str, Any]) -> dict[str, Any] | None:
    """Where a grasp executive sends the fingers for caging set ``cs`` (a record of
    :func:`caging_set_records` in the result document ``doc``): the set's inside formation
    as one 3D position per finger in metres in the log's fixed frame — planar sets at the
    height of the plane they were caged in (``caging_space.z_m``) — with the set's openings,
    the clearance and the finger radius.

    None when the set has no formation strictly inside it: its representative has fingers
    touching C⁺, which is no formation to send a robot to.
    """
    inside = cs.get("inside_formation")
    if not inside:
        return None
    space = doc.get("caging_space") or {}
    z = space.get("z_m")
    fingers = np.asarray(inside, dtype=float)
    if fingers.shape[1] == 2:
        fingers = np.column_stack([fingers, np.full(len(fingers), float(z or 0.0))])
    rec = {"frame_id": doc.get("fixed_frame"), "positions_m": fingers.tolist(),
           "max_opening_m": cs.get("max_opening"), "min_opening_m": cs.get("min_opening"),
           "clearance_m": cs.get("clearance"),
           "finger_radius_m": (doc.get("finger_radius") or {}).get("value_m")}
    if np.asarray(inside).shape[1] == 2:
        rec["z_m"] = z
        rec["z_source"] = space.get("z_source")
    return rec


def add_formations(doc: dict[str, Any]) -> None:
    """Give every caging set of ``doc["cage"]`` its ``formation``
    (:func:`caging_set_formation`), so a robot can read result.json without the report."""
    for cs in (doc.get("cage") or {}).get("caging_sets", []):
        cs["formation"] = caging_set_formation(cs, doc)


def cage_json(cm: CageMap, inputs: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``cage --json`` document (schema scan2cage.cage/1)."""
    return {
        "schema": CAGE_SCHEMA,
        "dimension": cm.dimension,
        "fingers": cm.fingers,
        "dispersion": cm.dispersion.name,
        "dispersion_units": "squared input length units",
        "opening_meaning": f"opening = √(dispersion / pairs summed): "
                           f"{cm.dispersion.opening_meaning}",
        "caging_sets_counted": ("up to relabelling the fingers" if cm.symmetric
                                else "per ordered finger labelling"),
        "ceiling": _finite(cm.ceiling),
        "tolerance": cm.tolerance,
        "inputs": inputs or {},
        "caging_sets": caging_set_records(cm),
        "parameters": {k: (_finite(v) if isinstance(v, float) else v)
                       for k, v in cm.parameters.items()},
        "stats": cm.stats,
    }


_MAP_ARRAYS = ("weights", "box", "cell_A", "cell_b", "cell_off", "inside_outer", "vertices",
               "ranks", "dstar", "set_of_vertex")
# what reading a damaged .npz can raise (zip structure, deflate stream, .npy header)
_READ_ERRORS = (OSError, EOFError, ValueError, KeyError, TypeError, NotImplementedError,
                RuntimeError, struct.error, zlib.error, zipfile.BadZipFile, tokenize.TokenError)


def _map_checksum(meta_text: str, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the metadata and every array's name, dtype, shape and bytes."""
    h = hashlib.sha256(meta_text.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return "sha256:" + h.hexdigest()


def save_cagemap(cm: CageMap, path: Path) -> None:
    """Save everything ``CageMap.query`` needs to an .npz file, with a checksum over it all."""
    meta = {
        "schema": MAP_SCHEMA,
        "dimension": cm.dimension,
        "dispersion": cm.dispersion.name,
        "symmetric": cm.symmetric,
        "ceiling": _finite(cm.ceiling),
        "tolerance": cm.tolerance,
        "scale": cm.scale,
        "caging_sets": [s.to_dict() for s in cm.caging_sets],
        "stats": cm.stats,
        "parameters": {k: (_finite(v) if isinstance(v, float) else v)
                       for k, v in cm.parameters.items()},
    }
    meta_text = json.dumps(meta, allow_nan=False)
    arrays = {"weights": cm.dispersion.weights, **{name: getattr(cm, name)
                                                   for name in _MAP_ARRAYS[1:]}}
    with open(path, "wb") as fh:
        np.savez_compressed(fh, meta=np.array(meta_text),
                            checksum=np.array(_map_checksum(meta_text, arrays)), **arrays)


def load_cagemap(path: str | Path) -> CageMap:
    """Read a cage map written by ``save_cagemap``; InvalidInput naming the file if it is not
    one or is damaged (unreadable, checksum mismatch, missing or inconsistent arrays)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read the cage map ({exc.strerror})") from exc
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # what np.load takes for an archive
        raise InvalidInput(f"{path}: not a scan2cage cage map (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            contents = {k: z[k] for k in z.files}
    except _READ_ERRORS as exc:
        raise InvalidInput(f"{path}: not a scan2cage cage map: damaged .npz archive "
                           f"({_reason(exc)})") from exc
    try:
        meta_text = str(contents.pop("meta"))
        meta = json.loads(meta_text)
        schema = meta.get("schema")
    except (KeyError, ValueError, AttributeError) as exc:
        raise InvalidInput(f"{path}: not a scan2cage cage map (no readable metadata: "
                           f"{_reason(exc)})") from exc
    if schema != MAP_SCHEMA:
        raise InvalidInput(f"{path}: schema {schema!r}, expected {MAP_SCHEMA!r} (a map from "
                           f"another scan2cage version: write it again with 'cage --save')")
    stored = str(contents.pop("checksum", ""))
    if stored != _map_checksum(meta_text, contents):
        raise InvalidInput(f"{path}: damaged cage map: its checksum does not match its contents")
    missing = [name for name in _MAP_ARRAYS if name not in contents]
    if missing:
        raise InvalidInput(f"{path}: damaged cage map: arrays {', '.join(missing)} missing")
    try:
        sets = tuple(
            CagingSet(int(s["id"]), float(s["max_dispersion"]), float(s["min_dispersion"]),
                      np.asarray(s["representative"], dtype=float), int(s["vertices"]),
                      bool(s["max_dispersion_at_least"]))
            for s in meta["caging_sets"]
        )
        ceiling = np.inf if meta["ceiling"] is None else float(meta["ceiling"])
        cm = CageMap(
            dimension=int(meta["dimension"]),
            dispersion=Dispersion(str(meta["dispersion"]), contents["weights"]),
            **{name: contents[name] for name in _MAP_ARRAYS[1:]},
            symmetric=bool(meta["symmetric"]),
            ceiling=ceiling,
            tolerance=float(meta["tolerance"]),
            scale=float(meta["scale"]),
            caging_sets=sets,
            stats=dict(meta["stats"]),
            parameters=dict(meta["parameters"]),
        )
        cm.validate()
    except (KeyError, TypeError, ValueError, InvalidInput) as exc:
        raise InvalidInput(f"{path}: damaged cage map: {_reason(exc)}") from exc
    return cm


def _reason(exc: BaseException) -> str:
    """An exception as a short phrase: a missing key is named as such."""
    if isinstance(exc, KeyError):
        return f"{exc.args[0]!r} missing" if exc.args else "a key missing"
    return str(exc) or type(exc).__name__

"""Damaged /tf in an otherwise good log: refused, skipped and counted, or sound — never unsound.

The log is the synthetic sample ``u_shape_ring12.mcap`` (12 LaserScans 30°
apart on a ring around a U, 10 Hz, one /tf sample world → base_link at each
scan's stamp, ground truth attached), rewritten here with /tf (or the stamps)
damaged the way real logs are. Each case checks the outcome against the truth
with the log's own assumptions; each control shows what the damage does to
bounds that trust the damaged TF (interpolating across one dropped sample
moves the laser 3 cm off its place and leaves a third or more of the object
outside P⁺, or, with the sample's 1 mm noise bound, makes the scans contradict each
other).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
from ingest_helpers import header
from shapely.geometry import shape

from scan2cage.app.config import LogFacts, load_config_file, resolve_config, settings_from
from scan2cage.cli import main
from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.ingest.fields import stamp_ns
from scan2cage.ingest.loader import log_data_kind, open_range_log, open_view_log
from scan2cage.ingest.source import open_log
from scan2cage.ingest.writer import Ros2LogWriter
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import bound_shapes, compute_bounds

SAMPLES = Path(__file__).resolve().parents[1] / "datasets" / "sample"
SOURCE = SAMPLES / "u_shape_ring12.mcap"
_LASER_FIELDS = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
                 "range_min", "range_max")


@dataclass(frozen=True)
class Source:
    """What the damaged logs are made of: the sample's messages, metadata and truth."""

    static: dict  # the /tf_static message
    poses: list  # per frame: the logged /tf transform (translation, rotation) dicts
    scans: list  # per frame: the LaserScan as a message dict
    stamps: list  # per frame: its stamp (ns)
    metadata: dict
    attachments: list
    truth: object  # shapely polygon
    tolerance: float  # the truth's surface tolerance (m)
    assumptions: SensorAssumptions


def _transform(ts) -> dict:
    tr, rot = ts.transform.translation, ts.transform.rotation
    return {"translation": {k: float(getattr(tr, k)) for k in "xyz"},
            "rotation": {k: float(getattr(rot, k)) for k in "xyzw"}}


@pytest.fixture(scope="module")
def src() -> Source:
    with open_log(SOURCE) as log:
        (static,) = [m.message for m in log.messages(["/tf_static"])]
        tfs = [m.message.transforms[0] for m in log.messages(["/tf"])]
        scans = [m.message for m in log.messages(["/scan"])]
        metadata, attachments = log.metadata(), log.attachments()
    files = {a.name: a.data for a in attachments}
    generation = json.loads(files["generation.json"])
    declared = generation["assumptions"]
    assumptions = SensorAssumptions(
        range_noise=declared["range_noise_bound_m"], min_thickness=declared["min_wall_thickness_m"],
        min_feature_radius=declared["min_feature_radius_m"], voxel_size=0.002)
    (st,) = static.transforms
    static_msg = {"transforms": [{"header": header(stamp_ns(st.header.stamp), st.header.frame_id),
                                  "child_frame_id": st.child_frame_id,
                                  "transform": _transform(st)}]}
    stamps = [stamp_ns(ts.header.stamp) for ts in tfs]
    assert stamps == [stamp_ns(s.header.stamp) for s in scans] and len(stamps) == 12
    return Source(static_msg, [_transform(ts) for ts in tfs],
                  [{**{k: getattr(s, k) for k in _LASER_FIELDS}, "ranges": s.ranges,
                    "intensities": s.intensities} for s in scans],
                  stamps, metadata, attachments, shape(json.loads(files["ground_truth.geojson"])),
                  declared["surface_tolerance_m"], assumptions)


N = 12
PERIOD = 100_000_000
_SRC: Source | None = None  # set by the autouse fixture below, for the write helpers


@pytest.fixture(autouse=True)
def _source(src):
    global _SRC
    _SRC = src


def tf_write(k: int, stamp: int | None = None, log_time: int | None = None,
             of: int | None = None, nan: bool = False):
    """A /tf write: frame ``of``'s logged pose (default ``k``'s) at frame ``k``'s stamp."""
    stamp = _SRC.stamps[k] if stamp is None else stamp
    transform = json.loads(json.dumps(_SRC.poses[k if of is None else of]))
    if nan:
        transform["rotation"]["z"] = float("nan")
    return ("/tf", "tf2_msgs/msg/TFMessage",
            {"transforms": [{"header": header(stamp, "world"), "child_frame_id": "base_link",
                             "transform": transform}]},
            stamp if log_time is None else log_time)


def scan_write(k: int, stamp: int | None = None):
    """Frame ``k``'s scan, stamped ``stamp`` (default its own), logged 1 ms after it."""
    stamp = _SRC.stamps[k] if stamp is None else stamp
    return ("/scan", "sensor_msgs/msg/LaserScan",
            {"header": header(stamp, "laser"), **_SRC.scans[k]}, stamp + 1_000_000)


def t(k: int, extra: int = 0) -> int:
    """Frame ``k``'s stamp plus ``extra`` ns."""
    return _SRC.stamps[k] + extra


def frames(**changed) -> list:
    """The log's writes: frame k's are ``changed[f"f{k}"]`` if given, else its TF and scan."""
    writes = [("/tf_static", "tf2_msgs/msg/TFMessage", _SRC.static, _SRC.stamps[0])]
    for k in range(N):
        writes += changed.get(f"f{k}", [tf_write(k), scan_write(k)])
    return writes


def write(path: Path, writes: list) -> Path:
    """The writes as an MCAP with the sample's metadata (scene, ROI) and attachments."""
    with Ros2LogWriter(path) as log:
        for topic, msgtype, message, log_time in writes:
            log.write(topic, msgtype, message, log_time)
        for name, record in _SRC.metadata.items():
            log.add_metadata(name, record)
        for a in _SRC.attachments:
            log.add_attachment(a.name, a.media_type, a.data)
    return path


def ingest(path: Path, **options) -> tuple[list, object]:
    with open_range_log(path, **options) as log:
        scans = list(log.records())
        return scans, log.report


def violations(path: Path, **options) -> tuple[float, float]:
    """(object area outside P⁺, P⁻ area outside the object), as fractions of the object
    (the truth within its surface tolerance, as in tests/test_bounds_pipeline.py)."""
    bounds = compute_bounds(path, assumptions=_SRC.assumptions, **options)
    inner, outer = bound_shapes(bounds)
    truth, tol = _SRC.truth, _SRC.tolerance
    missed = truth.buffer(-tol).difference(outer).area / truth.area
    wrong = inner.difference(truth.buffer(tol)).area / truth.area
    return missed, wrong


def damage_shows(path: Path, **options) -> bool:
    """The bounds from a log that trusts the damaged TF break: a share of the object is
    outside P⁺ or P⁻ outside it, or the scans contradict each other (refused)."""
    try:
        return max(violations(path, **options)) > 0.01
    except InvalidGeometry as exc:
        return "contradict the assumptions" in str(exc)


def assert_sound(path: Path, **options) -> None:
    missed, wrong = violations(path, **options)
    assert missed < 1e-9 and wrong < 1e-9


def test_the_undamaged_log_is_used_whole_and_sound(tmp_path):
    path = write(tmp_path / "good.mcap", frames())
    scans, report = ingest(path)
    assert len(scans) == N and not report.skipped and not report.warnings
    assert report.parameters["tf_max_gap_ns"] == {"world -> base_link": 150_000_000}
    assert report.parameters["tf_max_gap_source"].startswith("derived: 1.5 ×")
    assert_sound(path)


@pytest.mark.parametrize("damage", ["dropped", "nan"])
def test_a_tf_gap_skips_and_counts_the_scan_in_it(tmp_path, damage):
    nan = tf_write(5, nan=True)
    path = write(tmp_path / f"{damage}.mcap",
                 frames(f5=[scan_write(5)] if damage == "dropped" else [nan, scan_write(5)]))
    scans, report = ingest(path)
    assert [s.source for s in scans] == [f"/scan#{k}" for k in range(N) if k != 5]
    reason = "/scan: TF gap beyond the maximum interpolation gap, no transform laser -> world"
    assert report.skipped[reason] == 1
    assert "samples at 1700000000400000000 and 1700000000600000000 ns, 0.2 s apart" in \
        report.skip_examples[reason]
    if damage == "nan":
        assert report.skipped["/tf: unusable transform world -> base_link (not finite)"] == 1
    assert sum(report.skipped.values()) == (1 if damage == "dropped" else 2)
    assert_sound(path)
    # Control: allowed to interpolate across the gap, the bounds lose part of the object.
    assert damage_shows(path, max_tf_gap=0.25)


def test_disagreeing_tf_samples_at_one_stamp_skip_the_scan(tmp_path):
    # a second world → base_link at frame 5's stamp, with frame 6's pose, logged first
    path = write(tmp_path / "conflict.mcap",
                 frames(f5=[tf_write(5, of=6), tf_write(5), scan_write(5)]))
    scans, report = ingest(path)
    assert len(scans) == N - 1
    assert dict(report.skipped) == {"/scan: ambiguous transform laser -> world": 1}
    assert report.warnings == ["/tf: transform world -> base_link: 1 ambiguous stamp(s) "
                               "(samples with different poses)"]
    assert_sound(path)
    # Control: the second pose alone (what picking one silently may give) breaks the bounds.
    assert damage_shows(write(tmp_path / "picked.mcap",
                              frames(f5=[tf_write(5, of=6), scan_write(5)])))


def test_repeated_identical_tf_samples_are_harmless(tmp_path):
    path = write(tmp_path / "repeat.mcap", frames(f5=[tf_write(5), tf_write(5), scan_write(5)]))
    scans, report = ingest(path)
    assert len(scans) == N and not report.skipped
    assert report.warnings == ["/tf: transform world -> base_link: 1 repeated sample(s) dropped"]


def test_out_of_order_tf_is_sorted_in_skipped_or_refused(tmp_path):
    def tf5_at(log_time):
        return tf_write(5, log_time=t(0) + log_time)

    # 1. frame 6's sample logged before frame 5's, both before scan 5: sorted in, all used
    path = write(tmp_path / "sorted.mcap", frames(
        f5=[tf_write(6, log_time=t(0) + 5 * PERIOD), tf5_at(5 * PERIOD + 500_000), scan_write(5)],
        f6=[scan_write(6)]))
    scans, report = ingest(path)
    assert len(scans) == N and not report.skipped
    assert report.warnings == ["/tf: transform world -> base_link: 1 sample(s) out of time "
                               "order sorted in"]
    assert_sound(path)
    # 2. frame 5's sample logged after frame 6's: scan 5 is posed as soon as frame 6's
    # arrives, across the gap, so it is skipped; the late sample is sorted in
    path = write(tmp_path / "late.mcap", frames(
        f5=[scan_write(5)], f6=[tf_write(6), tf5_at(6 * PERIOD + 500_000), scan_write(6)]))
    scans, report = ingest(path)
    assert len(scans) == N - 1 and sum(report.skipped.values()) == 1
    assert "sorted in" in report.warnings[0]
    assert_sound(path)
    # 3. ... logged after scan 6 was posed from frame 6's sample: refused, naming it
    path = write(tmp_path / "later.mcap", frames(
        f5=[scan_write(5)], f7=[tf_write(7), scan_write(7), tf5_at(7 * PERIOD + 2_000_000)]))
    with pytest.raises(InvalidInput, match=r"later\.mcap: /tf#7: transform world -> base_link "
                                           r"at 1700000000500000000 ns arrived after a lookup "
                                           r"had used its sample at 1700000000600000000 ns"):
        ingest(path)
    assert main(["bounds", str(path), "-o", str(tmp_path / "out")]) == 2


def test_colliding_stamps_with_their_own_poses_are_refused_or_skipped(tmp_path):
    """A log whose stamps lost their digits: several scans and poses at one instant."""
    # every frame at one stamp (the CARMEN %g case): nothing is left, the log is refused
    path = write(tmp_path / "one_stamp.mcap", frames(**{
        f"f{k}": [tf_write(k, stamp=t(0)), scan_write(k, stamp=t(0))] for k in range(N)}))
    with pytest.raises(InvalidInput, match=r"no usable message.*'/scan: ambiguous transform "
                                           r"laser -> world': 12"):
        ingest(path)
    # frames 4 … 7 at frame 4's stamp: those 4 are skipped, the rest is sound
    t4 = t(0) + 4 * PERIOD
    path = write(tmp_path / "some.mcap", frames(**{
        f"f{k}": [tf_write(k, stamp=t4), scan_write(k, stamp=t4)] for k in range(4, 8)}))
    scans, report = ingest(path)
    assert len(scans) == N - 4
    assert dict(report.skipped) == {"/scan: ambiguous transform laser -> world": 4}
    assert report.warnings[0].startswith("/scan: 3 message(s) repeat the header stamp of an "
                                         "earlier /scan message (first: /scan#5 has the stamp "
                                         "1700000000400000000 ns of /scan#4)")
    assert_sound(path)
    # Control: with only frame 4's pose at that stamp (one picked), the bounds are unsound.
    assert damage_shows(write(tmp_path / "picked.mcap", frames(**{
        f"f{k}": [scan_write(k, stamp=t4)] for k in range(5, 8)})))


def test_max_tf_gap_flag_and_config_reach_the_ingest_report(tmp_path):
    path = write(tmp_path / "dropped.mcap", frames(f5=[scan_write(5)]))
    out = tmp_path / "b"
    # accepting the gap interpolates a wrong pose; with the log's 1 mm noise bound that is
    # refused as contradictory (tested above), so a looser noise lets the bounds be written
    loose = ["--range-noise", "0.004"]
    assert main(["bounds", str(path), "-o", str(out), "--max-tf-gap", "0.25", *loose]) == 0
    doc = json.loads((out / "bounds.json").read_text())
    assert doc["ingest"]["parameters"]["tf_max_gap_ns"] == 250_000_000
    assert doc["ingest"]["parameters"]["tf_max_gap_source"] == "given"
    assert doc["ingest"]["messages_skipped_total"] == 0
    assert main(["bounds", str(path), "-o", str(out), *loose]) == 0
    assert json.loads((out / "bounds.json").read_text())["ingest"]["messages_skipped_total"] == 1
    # run / batch: flag > config file, validated, in the recorded parameters
    toml = tmp_path / "c.toml"
    toml.write_text("max_tf_gap = 0.3\n")
    facts = LogFacts(2, "range")
    cfg = resolve_config(settings_from({}, load_config_file(toml)), facts)
    assert (cfg.max_tf_gap, cfg.sources["max_tf_gap"]) == (0.3, "config")
    cfg = resolve_config(settings_from({"max_tf_gap": 0.2}, load_config_file(toml)), facts)
    assert cfg.parameters()["max_tf_gap"] == {"value": 0.2, "source": "flag"}
    assert resolve_config(settings_from({}), facts).max_tf_gap is None
    toml.write_text("max_tf_gap = -1\n")
    with pytest.raises(InvalidInput, match="max_tf_gap must be a positive number"):
        resolve_config(settings_from({}, load_config_file(toml)), facts)


def test_sample_logs_lose_nothing_to_the_tf_rules():
    logs = sorted(SAMPLES.glob("*.mcap"))
    assert len(logs) >= 14  # the whole sample set, as generate_sample.py lists it
    for path in logs:
        kind = log_data_kind(path)
        with (open_range_log if kind == "range" else open_view_log)(path) as src:
            used = sum(1 for _ in (src.records() if kind == "range" else src.views()))
            report = src.report
        assert used > 0 and not report.skipped and not report.warnings, path.name
        assert report.parameters["tf_max_gap_ns"] == {"world -> base_link": 150_000_000}


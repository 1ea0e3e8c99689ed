"""Run parameters: precedence flag > config file > log metadata > default, each source recorded."""

from __future__ import annotations

import math

import pytest

from scan2cage.app.config import LogFacts, load_config_file, resolve_config, settings_from
from scan2cage.app.fingerprint import fingerprint
from scan2cage.errors import InvalidInput
from scan2cage.perception.assumptions import SensorAssumptions

GENERATION = {"assumptions": {"range_noise_bound_m": 0.003, "surface_tolerance_m": 1e-5,
                              "min_wall_thickness_m": 0.02, "min_feature_radius_m": 0.005,
                              "pose_error_translation_m": 0.001,
                              "pose_error_rotation_rad": 0.002},
              "support_plane_z_m": 0.75}


def test_each_value_comes_from_the_highest_source_that_has_it(tmp_path):
    cfg_file = tmp_path / "run.toml"
    cfg_file.write_text("fingers = 4\nceiling = 0.01\n[assumptions]\nrange_noise = 0.002\n"
                        "min_thickness = 0.05\n")
    settings = settings_from({"fingers": 3, "min_thickness": 0.04}, load_config_file(cfg_file))
    cfg = resolve_config(settings, LogFacts(2, "range", GENERATION))
    params, assumed = cfg.parameters(), cfg.assumption_records()
    assert params["fingers"] == {"value": 3, "source": "flag"}
    assert params["ceiling"] == {"value": 0.01, "source": "config"}
    assert params["dispersion"] == {"value": "pairwise", "source": "default"}
    assert assumed["min_thickness"] == {"value": 0.04, "source": "flag"}
    assert assumed["range_noise"] == {"value": 0.002, "source": "config"}
    assert assumed["min_feature_radius"]["value"] == 0.005
    assert assumed["min_feature_radius"]["source"].startswith("log (generation.json")
    assert assumed["neighbour_gap"] == {"value": SensorAssumptions().neighbour_gap,
                                        "source": "default"}


def test_a_synthetic_logs_declared_error_bound_includes_its_surface_tolerance():
    cfg = resolve_config(settings_from({}), LogFacts(2, "range", GENERATION))
    assert math.isclose(cfg.assumptions.range_noise, 0.003 + 1e-5)
    assert cfg.assumptions.pose_error_rotation == 0.002
    # 2D: the grid cell follows ρ (a resolution, sound at any value) and τ follows the cell
    assert cfg.assumptions.voxel_size == pytest.approx(0.0005)  # 0.1 ρ, ρ = 5 mm
    assert cfg.sources["assumptions.voxel_size"].startswith("derived")
    assert cfg.simplify_tolerance == cfg.assumptions.voxel_size


def test_3d_logs_cut_at_the_declared_table_and_2d_logs_do_not():
    assert resolve_config(settings_from({}), LogFacts(3, "range", GENERATION)).z_cut == 0.75
    assert resolve_config(settings_from({}), LogFacts(2, "range", GENERATION)).z_cut is None
    flagged = resolve_config(settings_from({"z_cut": 0.8}), LogFacts(3, "range", GENERATION))
    assert (flagged.z_cut, flagged.sources["z_cut"]) == (0.8, "flag")


def test_a_real_log_without_metadata_uses_the_defaults():
    cfg = resolve_config(settings_from({}), LogFacts(3, "range"))
    assert cfg.assumptions == SensorAssumptions()
    assert all(v == "default" for k, v in cfg.sources.items() if k.startswith("assumptions."))


@pytest.mark.parametrize("text, message", [
    ("fingrs = 3\n", "unknown keys ['fingrs']"),
    ("[assumptions]\nrange_nois = 1\n", "unknown assumptions ['range_nois']"),
    ("fingers = \n", "not valid TOML"),
])
def test_config_file_mistakes_are_named(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InvalidInput, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config_file(path)


@pytest.mark.parametrize("flags, message", [
    ({"fingers": 1}, "fingers must be a whole number of at least 2"),
    ({"space": "4d"}, "space must be one of"),
    ({"ceiling": -1.0}, "ceiling must be a positive number"),
    ({"range_noise": 0.02}, "min_thickness t = 0.02 m must exceed 2·range_noise"),
])
def test_bad_values_are_rejected(flags, message):
    with pytest.raises(InvalidInput, match=message):
        resolve_config(settings_from(flags), LogFacts(2, "range", GENERATION))


def test_fingerprint_changes_with_bytes_and_values_but_not_with_where_a_value_came_from(tmp_path):
    log = tmp_path / "a.mcap"
    log.write_bytes(b"one")
    base = fingerprint(log, settings_from({"fingers": 3}))
    assert fingerprint(log, settings_from({}, {"fingers": 3}))["digest"] == base["digest"]
    assert fingerprint(log, settings_from({"fingers": 4}))["digest"] != base["digest"]
    log.write_bytes(b"two")
    assert fingerprint(log, settings_from({"fingers": 3}))["digest"] != base["digest"]


def test_a_colour_log_uses_each_points_own_noise_unless_told_otherwise():
    """Multi-view points carry their own ε; a global default of 5 mm would both loosen the
    bounds and reject thin-walled objects (t must exceed 2ε)."""
    gen = {"assumptions": {"min_wall_thickness_m": 0.01, "min_feature_radius_m": 0.005}}
    cfg = resolve_config(settings_from({}), LogFacts(3, "colour", gen))
    assert cfg.assumptions.range_noise == 0.0
    assert "own" in cfg.sources["assumptions.range_noise"]
    told = resolve_config(settings_from({"range_noise": 0.001}), LogFacts(3, "colour", gen))
    assert told.assumptions.range_noise == 0.001
    assert told.sources["assumptions.range_noise"] == "flag"


def _run_flags(*flags: str):
    from scan2cage.cli import build_parser

    return build_parser().parse_args(["run", "log.mcap", "-o", "out", *flags])


@pytest.mark.parametrize("command", ["run", "batch"])
def test_every_run_parameter_is_a_flag_whose_help_states_its_default(command, capsys):
    from scan2cage.app.config import RUN_DEFAULTS, RUN_PARAMETERS
    from scan2cage.cli import main

    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse wraps lines, also at hyphens
    assert RUN_DEFAULTS == {p.name: p.default for p in RUN_PARAMETERS}
    for p in RUN_PARAMETERS:
        assert f"[{p.option}" in text
        # the help line as the table writes it, default included
        assert "".join(p.help_text().split()) in text
    unset = vars(_run_flags())
    assert all(unset[name] is None for name in RUN_DEFAULTS)  # resolved later, with sources


@pytest.mark.parametrize(("name", "flags", "toml"), [
    ("coacd_threshold", ("--coacd-threshold", "2"), "coacd_threshold = 2.0"),
    ("slice_thickness", ("--slice-thickness", "-1"), "slice_thickness = -1.0"),
    ("audit_samples", ("--audit-samples", "-1"), "audit_samples = -1"),
    ("slice_height", ("--slice-height", "nan"), "slice_height = nan"),
])
def test_a_flag_is_refused_by_the_check_a_config_file_gets(tmp_path, capsys, name, flags, toml):
    path = tmp_path / "run.toml"
    path.write_text(toml + "\n")
    with pytest.raises(InvalidInput) as from_file:
        load_config_file(path)
    with pytest.raises(SystemExit) as exc:
        _run_flags(*flags)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flags[0]}: {name}" in err
    assert str(from_file.value).split(": ", 1)[1] in err


def test_flags_give_the_values_the_table_reads():
    args = _run_flags("--roi=-1,0,1,2", "--topic", "/a", "--topic", "/b", "--no-audit",
                      "--object", "2", "--max-range", "inf", "--fingers", "3")
    assert args.roi == (-1.0, 0.0, 1.0, 2.0) and args.topics == ["/a", "/b"]
    assert args.audit is False and args.scene_object == 2 and args.fingers == 3
    assert math.isinf(args.max_range)

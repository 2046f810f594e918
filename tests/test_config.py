import pytest
import yaml

from dvs_hw.cli import main
from dvs_hw.config import ConfigError, apply_override, load_config, parse_config


def write(tmp_path, data, name="c.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_valid_config_and_defaults(base_cfg, tmp_path):
    cfg = load_config(write(tmp_path, base_cfg))
    assert cfg.controller.k0 == 3.0 and cfg.loop.rate_hz == 30
    assert cfg.plugin_config("rig").width == 160


def test_unknown_top_level_key_names_file_path_and_allowed(base_cfg, tmp_path):
    base_cfg["controler"] = {"k0": 2}
    p = write(tmp_path, base_cfg)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "controler: unknown key" in msg and "controller" in msg


def test_unknown_nested_key_lists_allowed(base_cfg, tmp_path):
    base_cfg["controller"]["kzero"] = 2
    with pytest.raises(ConfigError, match=r"controller\.kzero: unknown key; allowed here: law, k0"):
        load_config(write(tmp_path, base_cfg))


def test_unknown_plugin_key_is_checked_against_the_plugins_model(base_cfg, tmp_path):
    base_cfg["rig"]["widht"] = 320
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, base_cfg))
    assert "rig.widht: unknown key" in str(e.value) and "width" in str(e.value)


def test_wrong_type_names_the_key_and_the_value(base_cfg, tmp_path):
    base_cfg["loop"]["rate_hz"] = "fast"
    with pytest.raises(ConfigError, match=r"loop\.rate_hz: .*number.*'fast'"):
        load_config(write(tmp_path, base_cfg))
    base_cfg["loop"]["rate_hz"] = -5
    with pytest.raises(ConfigError, match=r"loop\.rate_hz: .*greater than 0"):
        load_config(write(tmp_path, base_cfg))


def test_bad_literal_lists_choices(base_cfg):
    base_cfg["controller"]["law"] = "magic"
    with pytest.raises(ConfigError, match=r"depth_invariant.*constant.*'magic'"):
        parse_config(base_cfg)


def test_missing_plugin_lists_installed(base_cfg):
    base_cfg["tracker"] = {"plugin": "nonexistent"}
    with pytest.raises(ConfigError) as e:
        parse_config(base_cfg)
    assert "no tracker plugin named 'nonexistent'" in str(e.value)
    assert "threshold" in str(e.value)


def test_needs_devices():
    with pytest.raises(ConfigError, match="give a `rig:` section"):
        parse_config({"tracker": {"plugin": "threshold"}})


def test_overrides_leave_the_input_mapping_alone(base_cfg):
    import copy

    before = copy.deepcopy(base_cfg)
    parse_config(base_cfg, overrides=["controller.k0=1.5", "rig.trajectory.position=[2, 0, 0]"])
    assert base_cfg == before


def test_cross_section_checks(base_cfg):
    with pytest.raises(ConfigError, match=r"k_max .* diverges"):
        parse_config(base_cfg, overrides=["loop.rate_hz=5"])
    with pytest.raises(ConfigError, match=r"exceeds controller\.k_max"):
        parse_config(base_cfg, overrides=["controller.k0=25"])
    with pytest.raises(ConfigError, match=r"only the placeholders \{name\} and \{time\}"):
        parse_config(base_cfg, overrides=["record.path=runs/{date}.mcap"])
    with pytest.raises(ConfigError, match="parallel"):
        parse_config(base_cfg, overrides=["kinematics.tilt_axis=[0, 0, 1]"])
    with pytest.raises(ConfigError, match="initial_deg"):
        parse_config(base_cfg, overrides=["rig.joints.initial_deg=[0, 80]"])


def test_sim_clock_needs_a_simulated_rig():
    from dvs_hw.app import choose_clock

    cfg = parse_config({"camera": {"plugin": "opencv", "source": "/dev/video0"},
                        "actuator": {"plugin": "dryrun"}, "tracker": {"plugin": "threshold"},
                        "loop": {"clock": "sim"}})
    with pytest.raises(ConfigError, match="clock=sim needs a simulated rig"):
        choose_clock(cfg)


def test_overrides(base_cfg):
    cfg = parse_config(base_cfg, overrides=["controller.k0=1.5", "loop.rate_hz=60",
                                            "rig.trajectory.position=[2, 0, 0]"])
    assert cfg.controller.k0 == 1.5 and cfg.loop.rate_hz == 60
    assert cfg.plugin_config("rig").trajectory.position == (2.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_config(base_cfg, overrides=["controller.k0"])
    with pytest.raises(ConfigError, match=r"controller\.k0: .*greater than 0"):
        parse_config(base_cfg, overrides=["controller.k0=-1"])
    d = {"a": 1}
    with pytest.raises(ConfigError, match="not a mapping"):
        apply_override(d, "a.b=2")


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_check_command_exit_codes(base_cfg, tmp_path, capsys):
    assert main(["check", str(write(tmp_path, base_cfg))]) == 0
    assert "OK" in capsys.readouterr().out
    base_cfg["loop"]["bogus"] = 1
    assert main(["check", str(write(tmp_path, base_cfg))]) == 2
    assert "loop.bogus: unknown key" in capsys.readouterr().err
    # usage errors are 1, not argparse's 2 (which here means an invalid config)
    for argv in (["run"], ["run", "x.yaml", "--duration", "-1"], ["no-such-command"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 1, argv
    assert "error:" in capsys.readouterr().err


def test_shipped_configs_validate():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "configs"

    paths = sorted(root.glob("*.yaml"))
    assert len(paths) >= 9
    for p in paths:  # make setup installs every plugin: each shipped config must validate
        load_config(p)


def test_config_reference_is_up_to_date(tmp_path):
    """docs/config.md is generated from the models: regenerate it when a model changes
    (``.venv/bin/python tools/gen_config_doc.py``)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "config.md"
    subprocess.run([sys.executable, str(root / "tools" / "gen_config_doc.py"), "--out",
                    str(out)], check=True, capture_output=True, cwd=root, timeout=60)
    assert out.read_text() == (root / "docs" / "config.md").read_text(), \
        "docs/config.md is stale: run tools/gen_config_doc.py"

import sys

from dvs_hw import registry
from dvs_hw.cli import main
from dvs_hw.config import parse_config


def test_builtin_pieces_are_entry_points():
    assert "planar" in registry.names("rig")
    assert {"threshold", "ground_truth"} <= set(registry.names("tracker"))
    info = {(i.kind, i.name): i for i in registry.discover()}
    assert info[("rig", "planar")].distribution == "dvs-hw"
    assert info[("rig", "planar")].ok


def _fake_dist(tmp_path, body):
    d = tmp_path / "broken_plugin-0.1.dist-info"
    d.mkdir()
    (d / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (d / "entry_points.txt").write_text(body)
    return tmp_path


def test_broken_plugin_is_listed_with_its_cause(tmp_path, monkeypatch, capsys):
    path = _fake_dist(tmp_path, "[dvs_hw.cameras]\nghostcam = no_such_module_xyz:Cam\n")
    monkeypatch.setattr(sys, "path", [str(path), *sys.path])
    infos = {i.name: i for i in registry.discover()}
    assert not infos["ghostcam"].ok
    assert "No module named 'no_such_module_xyz'" in infos["ghostcam"].error
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "ghostcam" in out and "unavailable" in out and "planar" in out


def test_broken_plugin_in_config_names_plugin_and_cause(tmp_path, monkeypatch, base_cfg):
    path = _fake_dist(tmp_path, "[dvs_hw.trackers]\nghost = no_such_module_xyz:T\n")
    monkeypatch.setattr(sys, "path", [str(path), *sys.path])
    base_cfg["tracker"] = {"plugin": "ghost"}
    import pytest

    from dvs_hw.config import ConfigError

    with pytest.raises(ConfigError) as e:
        parse_config(base_cfg)
    assert "tracker plugin 'ghost'" in str(e.value) and "broken-plugin" in str(e.value)
    assert "No module named" in str(e.value)


def test_example_third_party_plugin_runs_in_the_loop(base_cfg):
    """plugins/example_dryrun is installed by `make setup` like any third-party plugin."""
    from dvs_hw.app import run_loop

    assert "dryrun" in registry.names("actuator")
    base_cfg["actuator"] = {"plugin": "dryrun", "rate_max": 1.0}
    base_cfg["loop"].update(clock="sim")
    s = run_loop(parse_config(base_cfg), duration_s=0.5)
    assert s["exit"]["code"] == 0
    assert s["plugins"]["actuator"] == "dryrun"
    assert s["devices"]["actuator"]["commands"] > 0


def test_core_imports_no_backend_library():
    import subprocess

    code = ("import sys, dvs_hw.cli, dvs_hw.app, dvs_hw.loop, dvs_hw.planar; "
            "bad = [m for m in ('sapien', 'serial', 'zenoh') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr

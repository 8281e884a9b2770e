"""Configs as the experiment interface: any field from the command line or a file, stored with a digest."""

import json
import subprocess
import sys

import pytest

from dualmanip.config import RunConfig, TrackerConfig, digest, resolve, to_dict
from dualmanip.errors import ConfigError
from dualmanip.methods.registry import get_method


def test_overrides_reach_the_nested_fields_and_a_file_comes_before_the_command_line(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        "interaction:\n  failures_to_replan: 5\n  deadband_m: 0.02\ndualmanip:\n  tracker:\n    readout:\n      name: rigid\n"
    )
    cfg = resolve(RunConfig, ["--interaction.failures-to-replan", "6", "--env.rates.camera_hz", "15"], file=f)
    assert cfg.interaction.failures_to_replan == 6  # the command line wins
    assert cfg.interaction.deadband_m == 0.02 and cfg.dualmanip.tracker.readout.name == "rigid"
    assert cfg.env.rates.camera_hz == 15.0
    assert resolve(RunConfig) == RunConfig()
    t = resolve(TrackerConfig, ["--correspondence.iterations", "15", "--readout.rigid.min-part-coverage", "None"])
    assert t.correspondence.iterations == 15 and t.readout.rigid.min_part_coverage is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["--dualmanip.tracker.readout.name", "rigd"], "Expected one of"),
        (["--interaction.failures-to-replan", "x"], "failures-to-replan"),
        (["--no-such-field", "1"], "Unrecognized"),
    ],
)
def test_a_bad_override_is_a_one_line_config_error(args, message):
    with pytest.raises(ConfigError, match=message) as info:
        resolve(RunConfig, args)
    assert "\n" not in str(info.value)


def test_a_bad_config_file_is_a_config_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("interaction: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid"):
        resolve(RunConfig, file=bad)
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(ConfigError, match="mapping"):
        resolve(RunConfig, file=tmp_path / "list.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        resolve(RunConfig, file=tmp_path / "missing.yaml")


def test_the_digest_follows_the_settings_and_the_config_reaches_the_method():
    base = RunConfig()
    other = resolve(RunConfig, ["--dualmanip.region-radius-m", "0.02", "--interaction.deadband-m", "0.0"])
    assert digest(base) == digest(RunConfig()) and digest(other) != digest(base)
    json.dumps(to_dict(other))  # plain data, storable
    m = get_method("dualmanip", config=other)
    assert m.adapter.config.region_radius_m == 0.02 and m.config.deadband_m == 0.0  # type: ignore[attr-defined]
    assert get_method("open-loop", config=other).config.max_replans == 0  # type: ignore[attr-defined]


def test_dualmanip_config_prints_the_resolved_config_and_fails_in_one_line():
    cmd = [sys.executable, "-m", "dualmanip.cli", "config"]
    ok = subprocess.run([*cmd, "--interaction.max-replans", "2"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    out = json.loads(ok.stdout)
    assert out["config"]["interaction"]["max_replans"] == 2 and len(out["digest"]) == 12
    bad = subprocess.run([*cmd, "--interaction.max-replans", "two"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and bad.stderr.count("\n") == 1 and "error" in bad.stderr

"""The configuration table: precedence, explicit layers, domains, read-only access, old names,
and the coercion rules the simulator's parameters share."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from flowodom.config import (
    SCHEMA,
    Config,
    build_config,
    coerce,
    default_config,
    for_log,
    parse_set,
    read_toml,
)
from flowodom.errors import ConfigError
from flowodom.evaluate.variants import _TABLE
from synth import planar_log


def test_precedence_defaults_meta_files_sets(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[noise]\nspeed_density = 0.3\ngyro_density = 0.004\n")
    meta = {"noise": {"speed_density": 0.2}, "motion": {"model": "holonomic"}}
    cfg = build_config(meta, [f], ["noise.speed_density=0.4"])
    assert cfg["noise"]["speed_density"] == 0.4  # --set wins
    assert cfg["noise"]["gyro_density"] == 0.004  # the file over the default
    assert cfg["motion"]["model"] == "holonomic"  # meta over the default
    assert cfg["site"]["planet"] == "earth"  # the default
    assert cfg.explicit == {
        "noise": {"speed_density": 0.4, "gyro_density": 0.004},
        "motion": {"model": "holonomic"},
    }


def test_a_config_layer_counts_only_its_explicit_keys() -> None:
    log = planar_log(duration=1.0, mount_yaw_deg=30.0)
    mine = build_config(sets=["noise.speed_density=0.07"])
    cfg = for_log(log, mine, ["motion.model=holonomic"])
    assert cfg["flow"]["mount_rpy_deg"] == [0.0, 0.0, 30.0]  # the log's, not mine's default
    assert cfg["noise"]["speed_density"] == 0.07
    assert cfg["motion"]["model"] == "holonomic"
    # A configuration already built from the log is taken as it is.
    again = for_log(log, cfg)
    assert again == cfg


def test_read_only_with_checked_names() -> None:
    cfg = default_config()
    assert cfg.speed.scale == cfg["speed"]["scale"] == "online"
    with pytest.raises(KeyError, match="unknown key speed.scael"):
        cfg["speed"]["scael"]
    with pytest.raises(AttributeError, match="unknown section"):
        cfg.sped  # noqa: B018
    with pytest.raises(TypeError):
        cfg["speed"]["scale"] = "none"  # type: ignore[index]
    # Lists come out as copies: editing one does not edit the configuration.
    rpy = cfg["flow"]["mount_rpy_deg"]
    rpy[0] = 5.0
    assert cfg["flow"]["mount_rpy_deg"] == [0.0, 0.0, 0.0]
    changed = cfg.replace({"speed": {"scale": "none"}})
    assert changed["speed"]["scale"] == "none" and cfg["speed"]["scale"] == "online"
    assert changed.explicit == {"speed": {"scale": "none"}}


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("noise.speed_density=nan", "must be a number, got nan"),
        ("noise.speed_density=inf", "outside its range"),
        ("noise.speed_density=1e200", "outside its range"),
        ("noise.gyro_density=-1", "outside its range"),
        ("site.latitude_deg=91", "outside its range [-90, 90]"),
        ("site.gravity=0", "outside its range"),
        ("online.window_s=1e-9", "outside its range"),
        ("attitude.imu_rate_hz=1e12", "outside its range"),
        ("attitude.tilt_order=2.5", "must be an integer"),
        ("flow.mount_rpy_deg=[0, nan, 0]", "must be a number, got nan"),
        ("flow.lever_arm_m=[0, inf, 0]", "outside its range"),
        ("flow.lever_arm_m=[0, 0]", "needs 3 values"),
        ("initial.sigma_tilt_deg=inf", "outside its range"),
        ("motion.model=sideways", "is not one of"),
        ("speed.clamp_when_stationary=1", "must be true or false"),
    ],
)
def test_domains_refuse_nonsense_in_one_line(item: str, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        build_config(sets=[item])
    assert message in str(e.value) and "\n" not in str(e.value)


def test_nan_is_a_value_only_where_the_default_is() -> None:
    assert math.isnan(build_config(sets=["site.latitude_deg=nan"])["site"]["latitude_deg"])
    assert build_config(sets=["attitude.tilt_order=3.0"])["attitude"]["tilt_order"] == 3
    assert math.isinf(build_config(sets=["online.memory_s=inf"])["online"]["memory_s"])


def test_every_default_lies_in_its_domain() -> None:
    for section, (_, keys) in SCHEMA.items():
        for key, spec in keys.items():
            assert coerce(
                f"{section}.{key}", spec.default, spec.default, "schema", domain=spec.domain
            ) == spec.default or math.isnan(spec.default)


def test_old_names_are_read_under_the_new_ones() -> None:
    cfg = build_config({"autocal": {"window_s": 4.0, "wheel_slip": 0.01}})
    assert cfg["online"]["window_s"] == 4.0 and cfg["wheels"]["slip"] == 0.01


def test_a_section_given_as_a_value_is_one_line() -> None:
    with pytest.raises(ConfigError, match=r"\[flow\] must be a table"):
        build_config({"flow": "metric"})


def test_set_needs_key_equals_value() -> None:
    with pytest.raises(ConfigError, match="expected section.key=value"):
        parse_set("motion.model holonomic")
    assert parse_set("a.b=[1, 2]") == {"a": {"b": [1, 2]}}
    assert parse_set("a.b=word") == {"a": {"b": "word"}}


@pytest.mark.parametrize("content", [b"\xff\xfe\x00binary", None])
def test_unreadable_config_files_are_one_line(tmp_path: Path, content: bytes | None) -> None:
    p = tmp_path / "c.toml"
    if content is None:
        p.mkdir()
    else:
        p.write_bytes(content)
    with pytest.raises(ConfigError) as e:
        read_toml(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_every_variant_sets_keys_that_exist() -> None:
    """A renamed key must not silently drop a row from `compare` and `report`."""
    for name, _, overrides, _ in _TABLE:
        cfg = default_config().replace(overrides, where=f"variant {name}")
        for section, keys in overrides.items():
            for key, value in keys.items():
                assert cfg[section][key] == value, name


def test_config_is_a_mapping_of_every_section() -> None:
    cfg = default_config()
    assert isinstance(cfg, Config) and list(cfg) == list(SCHEMA)
    assert cfg.to_dict()["speed"]["scale"] == "online"

"""The one configuration schema: defaults, TOML overlay, errors naming key, value and range."""

import tomllib

import pytest
from pydantic import BaseModel

from landsite.config import Config, format_config, load_config, replace
from landsite.errors import ConfigError


def test_defaults_are_valid_and_documented():
    cfg = load_config()
    assert cfg.camera.width == 640 and cfg.grid.cell_size == 2.0

    def walk(model):
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                walk(value)
            else:
                assert info.description, f"{type(model).__name__}.{name} has no description"
                assert info.json_schema_extra and "unit" in info.json_schema_extra, name

    walk(cfg)


def test_toml_overlay_keeps_other_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[camera]\nhfov_deg = 70.0\n")
    cfg = load_config(path)
    assert cfg.camera.hfov_deg == 70.0
    assert cfg.camera.width == 640


def test_unknown_key_is_named(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[camera]\nhfov = 70.0\n")
    with pytest.raises(ConfigError, match=r"unknown key 'camera\.hfov'"):
        load_config(path)
    path.write_text("[nosuchsection]\nx = 1\n")
    with pytest.raises(ConfigError, match="unknown key 'nosuchsection'"):
        load_config(path)


def test_out_of_range_names_key_value_and_range():
    with pytest.raises(ConfigError) as exc:
        load_config(overrides={"camera": {"width": 8}})
    msg = str(exc.value)
    assert "camera.width = 8" in msg and "[16, 8192]" in msg and "px" in msg
    with pytest.raises(ConfigError, match=r"grid\.cell_size = -1.0 .*\(0, 100\]"):
        load_config(overrides={"grid": {"cell_size": -1.0}})
    with pytest.raises(ConfigError, match="camera.width = 'wide'"):
        load_config(overrides={"camera": {"width": "wide"}})


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera\nwidth = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_show_output_is_valid_toml_that_round_trips():
    cfg = load_config(overrides={"camera": {"hfov_deg": 75.0}})
    text = format_config(cfg)
    assert "hfov_deg = 75.0  # deg, (0, 180)" in text
    assert Config.model_validate(tomllib.loads(text)) == cfg


def test_config_is_immutable_and_replace_validates():
    cfg = load_config()
    with pytest.raises(ValueError, match="frozen"):
        cfg.camera.width = 10
    assert replace(cfg, camera={"width": 800}).camera.width == 800
    with pytest.raises(ConfigError, match="camera.width"):
        replace(cfg, camera={"width": 1})


@pytest.mark.parametrize(("overrides", "message"), [
    ({"city": {"size_m": "300"}}, "city.size_m = '300' is a string; it must be a number (m): write the "
                                  "number without quotes"),
    ({"flight": {"navigation_noise": "yes"}}, "flight.navigation_noise = 'yes' is a string; it must be true "
                                              "or false: write true or false, without quotes"),
    ({"flight": {"navigation_noise": 1}}, "flight.navigation_noise = 1 is a whole number; it must be true or "
                                          "false"),
    ({"camera": {"width": 640.5}}, "camera.width = 640.5 is a number; it must be a whole number (px)"),
    ({"sensing": {"theta": "0.3"}}, "sensing.theta = '0.3' is a string; it must be a number or a list"),
    ({"mission": {"levels": [200.0, "40"]}}, "mission.levels.1 = '40' is a string; it must be a number (m)"),
    ({"prior": {"table": {"sidewalk": ["3", 1.0]}}}, "prior.table.sidewalk.0 = '3' is a string"),
    ({"segmentation": {"weights": 3}}, "segmentation.weights = 3 is a whole number; it must be a string"),
])
def test_types_are_strict_no_string_is_coerced(overrides, message):
    # GIVEN a value of the wrong type WHEN loaded THEN it is refused, naming key, value and type
    with pytest.raises(ConfigError) as exc:
        load_config(overrides=overrides)
    assert message in str(exc.value)


def test_whole_numbers_are_real_numbers_and_toml_pairs_are_pairs(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[city]\nsize_m = 300\n[mission]\nlevels = [200, 150, 110, 80, 40]\n"
                    "[prior.table]\nsidewalk = [3, 1]\n")
    cfg = load_config(path)
    assert cfg.city.size_m == 300.0 and isinstance(cfg.city.size_m, float)
    assert cfg.mission.levels[0] == 200.0 and isinstance(cfg.mission.levels[0], float)
    assert cfg.prior.table["sidewalk"] == (3.0, 1.0)
    assert replace(cfg, camera={"width": 800}).prior.table == cfg.prior.table  # a dump validates again


@pytest.mark.parametrize(("content", "message"), [
    ("[camera]\nwidth = 800\n".encode("utf-16"), "is not UTF-8 text"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "is not UTF-8 text"),
    (b"camera = 3\n", "camera = 3 is a whole number; it must be a table"),
])
def test_a_config_file_that_is_not_utf8_toml_is_refused(tmp_path, content, message):
    path = tmp_path / "c.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=message) as exc:
        load_config(path)
    assert "c.toml" in str(exc.value) or "camera" in str(exc.value)


def test_a_config_path_that_is_a_directory_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="is a directory, not a file"):
        load_config(tmp_path)


# ---- bounded: a configuration too large, too deep, or naming what is not a file ------------------


def test_a_huge_or_deep_configuration_is_one_short_line(tmp_path, capsys):
    from landsite.cli import main

    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    many = tmp_path / "many.toml"
    many.write_text("[camera]\n" + "".join(f"k{n} = {n}\n" for n in range(500)))
    big = tmp_path / "big.toml"
    big.write_text("[camera]\n" + "".join(f"k{n} = {n}\n" for n in range(200_000)))  # 2.5 MB
    for conf, message in ((deep, "is nested too deeply to be read"),
                          (many, "unknown key 'camera.k0' in section [camera]; unknown key 'camera.k1'"),
                          (big, "bytes, more than the 1048576 a configuration file may have")):
        assert main(["config", "--config", str(conf)]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and len(err) < 300, err
    assert "; and 497 more" in (main(["config", "--config", str(many)]), capsys.readouterr().err)[1]
    with pytest.raises(ConfigError, match="more than 10000 entries"):
        load_config(overrides={"camera": {f"k{n}": n for n in range(20_000)}})
    with pytest.raises(ConfigError, match="nested more than 16 deep"):
        nested: dict = {}
        cur = nested
        for _ in range(50):
            cur["a"] = {}
            cur = cur["a"]
        load_config(overrides={"prior": {"table": nested}})


def test_config_refuses_a_named_file_that_is_not_a_regular_file(tmp_path, capsys):
    from landsite.cli import main

    for value, message in (("/dev/zero", "is a device, FIFO or socket, not a regular file"),
                           (str(tmp_path), "is a directory, not a regular file"),
                           (str(tmp_path / "none.pt"), "cannot be read: No such file or directory")):
        conf = tmp_path / "w.toml"
        conf.write_text(f'[segmentation]\nweights = "{value}"\n')
        assert main(["config", "--config", str(conf)]) == 2
        err = capsys.readouterr().err
        assert "error: segmentation.weights = '" in err and message in err and len(err) < 300, err

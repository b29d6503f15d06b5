import pytest
import yaml

from alter.config import SCALES, load_config
from alter.errors import AlterError


@pytest.mark.parametrize("scale", SCALES)
def test_every_scale_validates(scale):
    config = load_config(scale)
    assert config["scale"] == scale


def test_defaults_are_filled_from_the_schema(tmp_path):
    path = tmp_path / "minimal.yaml"
    path.write_text("scale: smoke\n")
    config = load_config(str(path))
    assert config["seed"] == 0 and config["threads"] == 2


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("bogus=1", "unknown key bogus"),
        ("threads=-1", "key threads = -1"),
        ("threads=two", "key threads = 'two'"),
        ("scale=huge", "key scale = 'huge'"),
    ],
)
def test_bad_keys_give_one_line_naming_key_and_value(override, message):
    with pytest.raises(AlterError) as error:
        load_config("smoke", [override])
    assert message in str(error.value)
    assert "\n" not in str(error.value)


def test_unknown_scale_and_bad_yaml(tmp_path):
    with pytest.raises(AlterError, match="unknown scale 'huge'"):
        load_config("huge")
    broken = tmp_path / "broken.yaml"
    broken.write_text("scale: [smoke\n")
    with pytest.raises(AlterError, match=r"broken\.yaml: not valid YAML"):
        load_config(str(broken))


def test_scale_files_name_their_scale():
    from alter.config import CONFIG_DIR

    for scale in SCALES:
        assert yaml.safe_load((CONFIG_DIR / f"{scale}.yaml").read_text())["scale"] == scale


@pytest.mark.parametrize(
    ("value", "expected"),
    [("1e-9", 1e-9), ("2.5E3", 2500.0), ("0.001", 0.001), ("-1e-2", -0.01), ("1e", "1e"), ("e5", "e5")],
)
def test_overrides_read_exponent_numbers_as_numbers(value, expected):
    """YAML 1.1 leaves 1e-9 (no dot) a string; an override means the number."""
    from alter.config import _set_dotted

    config: dict = {}
    _set_dotted(config, f"adapt.retention_weight={value}")
    assert config["adapt"]["retention_weight"] == expected
    assert isinstance(config["adapt"]["retention_weight"], type(expected))
    if isinstance(expected, float) and expected > 0:
        assert (
            load_config("smoke", [f"adapt.retention_weight={value}"])["adapt"]["retention_weight"] == expected
        )

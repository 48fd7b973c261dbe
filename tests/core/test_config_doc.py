"""config/README.md is generated from the config schema, and the schema documents every key."""

import yaml

from testkit.config import REPO
from ultrasodm.core.config_doc import REGENERATE, fmt_type, fmt_value, iter_keys, main, missing_descriptions, render

SCHEMA = REPO / "workflow" / "schemas" / "config.schema.yaml"
CONFIG = REPO / "config" / "config.yaml"

TINY = {
    "properties": {
        "seed": {"type": "integer", "default": 0, "description": "master seed"},
        "data": {
            "type": "object",
            "description": "the dataset",
            "properties": {
                "root": {"type": "string", "default": "results/data", "description": "root | folder"},
                "size": {"type": "array", "items": {"type": "integer"}, "default": [64, 80]},
            },
        },
        "variants": {
            "type": "object",
            "description": "name -> entry",
            "additionalProperties": {
                "type": "object",
                "properties": {"role": {"enum": ["full", "extra"], "default": "extra", "description": "its role"}},
            },
        },
    }
}


def test_config_readme_is_what_the_generator_writes():
    schema = yaml.safe_load(SCHEMA.read_text())
    config = yaml.safe_load(CONFIG.read_text())
    page = (REPO / "config" / "README.md").read_text()
    assert page == render(schema, config), f"config/README.md is out of date: run `{REGENERATE}` (repository root)"


def test_every_schema_key_has_a_description():
    missing = missing_descriptions(yaml.safe_load(SCHEMA.read_text()))
    assert not missing, f"keys without a description in {SCHEMA.name}: {', '.join(missing)}"


def test_no_description_was_cut_short_by_yaml():
    """An unquoted description holding ', ' inside a flow mapping ({..., description: a, b}) parses
    as a cut description plus a stray key with a null value: every description must be one string."""

    def stray(node, path=""):
        if isinstance(node, dict):
            for k, v in node.items():
                if v is None and k != "default":
                    yield f"{path}.{k}"
                yield from stray(v, f"{path}.{k}")
        elif isinstance(node, list):
            for v in node:
                yield from stray(v, path)

    found = list(stray(yaml.safe_load(SCHEMA.read_text())))
    assert not found, f"quote these descriptions in {SCHEMA.name}: {found}"


def test_keys_are_walked_in_schema_order_with_variant_entries_as_name():
    assert [k for k, _ in iter_keys(TINY)] == [
        "seed",
        "data",
        "data.root",
        "data.size",
        "variants",
        "variants.<name>.role",
    ]
    assert missing_descriptions(TINY) == ["data.size"]


def test_types_and_defaults_read_as_a_config_file_writes_them():
    assert fmt_type({"type": ["integer", "null"]}) == "integer or null"
    assert fmt_type({"enum": ["a", None]}) == "one of a, null"
    assert fmt_type({"type": "array", "items": {"type": "number"}}) == "array of number"
    assert fmt_type({"oneOf": [{"type": "integer"}, {"type": "null"}, {"const": "scan"}]}) == "integer or null or scan"
    assert fmt_value({"a": [1, True], "b": None}) == "{a: [1, true], b: null}"
    assert fmt_value("") == '""'


def test_page_lists_every_key_with_the_config_value_where_it_differs():
    page = render(TINY, {"seed": 0, "data": {"size": [32, 40]}, "variants": {"m": {"role": "full", "label": "M"}}})
    assert page.startswith("<!-- Generated from")
    assert REGENERATE in page.splitlines()[0]
    assert "| `seed` | integer | 0 |  | master seed |" in page  # same as the default: no config column
    assert "| `data.size` | array of integer | [64, 80] | [32, 40] |  |" in page
    assert "root \\| folder" in page  # a pipe in a description does not break the table
    assert "## data\n\nThe dataset.\n" in page  # the section description, as a sentence
    assert "| `variants.<name>.role` | one of full, extra | extra |  | its role |" in page
    assert "| `m` | M | full |  |" in page  # the config's variants, listed


def test_check_mode_fails_on_a_stale_page(tmp_path, capsys):
    schema = tmp_path / "s.yaml"
    schema.write_text(yaml.safe_dump(TINY))
    page = tmp_path / "README.md"
    args = ["--schema", str(schema), "--config", str(tmp_path / "none.yaml")]
    page.write_text("stale\n")
    assert main([*args, "--check", str(page)]) == 1
    assert main(args) == 0
    page.write_text(capsys.readouterr().out)
    assert main([*args, "--check", str(page)]) == 0

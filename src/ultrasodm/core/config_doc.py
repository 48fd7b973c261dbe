"""``config/README.md``, generated from the config schema: every key with its type, default and description.

The schema (``workflow/schemas/config.schema.yaml``) is the one place a key is documented: its
``description:`` says what the key does and why its default (the evidence behind a default lives in
``docs/experiments.md``). This module turns it into the reference page; a test checks that the page
in the repository is what it generates and that no key lacks a description. Regenerate with::

    python -m ultrasodm.core.config_doc > config/README.md

(from the repository root; ``--schema`` and ``--config`` name other files). The ``config.yaml``
column shows the value of ``config/config.yaml`` where it differs from the schema's default.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any, Iterator, Mapping

import yaml

SCHEMA = "workflow/schemas/config.schema.yaml"
CONFIG = "config/config.yaml"
REGENERATE = "python -m ultrasodm.core.config_doc > config/README.md"
VARIANT_KEY = "<name>"  # the key path segment of a variant entry (variants.<name>.label)

_MISSING = object()

INTRO = """\
Every run reads `config/config.yaml` (the default reproduction: the built-in synthetic dataset,
sized for a 2-core machine without a GPU); `config/tusrec2024.yaml` holds the paper-scale settings
for the real TUS-REC2024 data on a GPU, and `config/ablations/*.yaml` add opt-in variants or data
regimes with `--configfile`. Every key is checked against the schema,
`{schema}`, before any job starts: an unknown key or a wrong value
stops the run with a message naming the key, and a key left out takes the schema's default. The
tables below list every key by section: its type, the schema's default, the value
`config/config.yaml` sets where it differs, and what the key does. The measurements behind the
defaults (dated runs, commit references, cross-validation numbers) are in `docs/experiments.md`;
the stages and their files in `docs/design.md`."""


def _one_line(text: Any) -> str:
    return re.sub(r"\s+", " ", str(text)).strip()


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def fmt_value(value: Any) -> str:
    """A value in YAML's flow style, as a config file would write it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(fmt_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {fmt_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, str):
        return '""' if value == "" else value
    return str(value)


def fmt_type(node: Mapping) -> str:
    """``integer``, ``number or null``, ``one of a, b``, ``array of integer`` ..."""
    if "enum" in node:
        return "one of " + ", ".join(fmt_value(v) for v in node["enum"])
    if "const" in node:
        return fmt_value(node["const"])
    for combined in ("oneOf", "anyOf"):
        if combined in node:
            return " or ".join(fmt_type(option) for option in node[combined])
    kinds = node.get("type", "any")
    kinds = [kinds] if isinstance(kinds, str) else list(kinds)
    words = []
    for kind in kinds:
        if kind == "array" and isinstance(node.get("items"), Mapping):
            items = node["items"]
            words.append("array of " + (fmt_type(items) if ("type" in items or "enum" in items) else "any"))
        else:
            words.append(kind)
    return " or ".join(words)


def iter_keys(schema: Mapping, prefix: str = "") -> Iterator[tuple[str, Mapping]]:
    """``(dotted key, schema node)`` of every key below ``schema`` (objects too), in schema order.
    A map of free names (``variants``) continues with ``<name>`` as the key of an entry."""
    for name, node in (schema.get("properties") or {}).items():
        key = f"{prefix}{name}"
        yield key, node
        yield from iter_keys(node, key + ".")
        extra = node.get("additionalProperties")
        if isinstance(extra, Mapping):
            yield from iter_keys(extra, f"{key}.{VARIANT_KEY}.")


def missing_descriptions(schema: Mapping) -> list[str]:
    """Keys of the schema without a (non-empty) ``description``."""
    return [key for key, node in iter_keys(schema) if not _one_line(node.get("description", ""))]


def _lookup(config: Mapping | None, key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return _MISSING
        node = node[part]
    return node


def _row(key: str, node: Mapping, config: Mapping | None, shown: str) -> str:
    default = fmt_value(node["default"]) if "default" in node else ""
    value = _lookup(config, key) if VARIANT_KEY not in key else _MISSING
    is_object = node.get("type") == "object" and "properties" in node
    local = ""
    if value is not _MISSING and not is_object and ("default" not in node or value != node["default"]):
        local = fmt_value(value)
    cells = [f"`{shown}`", fmt_type(node), default, local, _one_line(node.get("description", ""))]
    return "| " + " | ".join(_cell(c) if i else c for i, c in enumerate(cells)) + " |"


TABLE_HEAD = ["| key | type | default | config.yaml | description |", "|---|---|---|---|---|"]


def _variants_table(config: Mapping | None) -> list[str]:
    entries = (config or {}).get("variants") or {}
    if not entries:
        return []
    lines = [
        "",
        f"The variants of `{CONFIG}` (each trained for every seed; `rule all` picks up any entry added):",
        "",
        "| variant | label | role | description |",
        "|---|---|---|---|",
    ]
    for name, spec in entries.items():
        spec = spec or {}
        cells = [
            f"`{name}`",
            str(spec.get("label") or name),
            str(spec.get("role", "extra")),
            spec.get("description", ""),
        ]
        lines.append("| " + " | ".join(_cell(_one_line(c)) for c in cells) + " |")
    return lines


def render(schema: Mapping, config: Mapping | None = None, schema_name: str = SCHEMA) -> str:
    """The whole page."""
    lines = [
        f"<!-- Generated from {schema_name} by `{REGENERATE}`;",
        "     edit the schema's descriptions (or config/config.yaml), then regenerate. -->",
        "# Configuration keys",
        "",
        INTRO.format(schema=schema_name),
    ]
    props = schema.get("properties") or {}
    top = [(k, n) for k, n in props.items() if not (n.get("type") == "object")]
    if top:
        lines += ["", "## Top level", "", *TABLE_HEAD]
        lines += [_row(k, n, config, k) for k, n in top]
    for section, node in props.items():
        if node.get("type") != "object":
            continue
        lines += ["", f"## {section}", ""]
        about = _one_line(node.get("description", ""))
        if about:
            lines += [about[0].upper() + about[1:] + ("" if about.endswith(".") else "."), ""]
        lines += TABLE_HEAD
        rows = [(k, n) for k, n in iter_keys({"properties": {section: node}}) if k != section]
        lines += [_row(k, n, config, k) for k, n in rows]
        if isinstance(node.get("additionalProperties"), Mapping) and section == "variants":
            lines += _variants_table(config)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Print config/README.md, generated from the config schema.")
    parser.add_argument("--schema", default=SCHEMA, help=f"the config schema (default: {SCHEMA})")
    parser.add_argument("--config", default=CONFIG, help=f"the default config shown beside it (default: {CONFIG})")
    parser.add_argument("--check", metavar="PAGE", help="exit 1 when PAGE differs from the generated text")
    args = parser.parse_args(argv)
    schema = yaml.safe_load(Path(args.schema).read_text())
    config = yaml.safe_load(Path(args.config).read_text()) if Path(args.config).exists() else None
    text = render(schema, config, args.schema)
    if args.check:
        if Path(args.check).read_text() != text:
            print(f"{args.check} is out of date: run `{REGENERATE}`", file=sys.stderr)
            return 1
        return 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

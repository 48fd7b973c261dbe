"""The pipeline config outside Snakemake, exactly as the workflow sees it.

``config/config.yaml``, a config file merged on top (recursively, as ``--configfile`` does) and
overrides on top of that, validated against ``workflow/schemas/config.schema.yaml`` with the
schema's defaults filled in by the same ``snakemake.utils.validate`` call as ``rules/common.smk``:
scripts, benchmarks and tests that build a config get the same defaults as a workflow run.

The paths are the repository's (the package is installed editable from it, see README).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Mapping, Sequence

import jsonschema
import yaml

from ultrasodm.core.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]
DEFAULT_CONFIG = REPO / "config" / "config.yaml"
SCHEMA = REPO / "workflow" / "schemas" / "config.schema.yaml"


def read_yaml_mapping(path: str | Path) -> dict:
    """A YAML file holding a mapping; one-line ConfigError naming the file otherwise."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})".splitlines()[0]) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping, got {type(data).__name__}")
    return data


def drop_unset_variants(cfg: dict) -> dict:
    """Remove the variants that a config merged on top sets to null (``variants: {cnn_of: null}``),
    so that an overlay runs a subset of the rows (config/ablations/tusrec_scale_smoke.yaml). In
    place, before validation (a variant entry is a mapping); returns ``cfg``."""
    variants = cfg.get("variants")
    if isinstance(variants, dict):
        for name in [name for name, entry in variants.items() if entry is None]:
            del variants[name]
    return cfg


def load_config(
    configfile: str | Path | Sequence[str | Path] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    base: str | Path = DEFAULT_CONFIG,
    schema: str | Path = SCHEMA,
) -> dict:
    """``base``, then ``configfile`` (or several, in order, as ``--configfile a.yaml b.yaml``), then
    ``overrides`` merged on top; variants set to null dropped; validated, defaults filled."""
    # here, not at the top: Snakemake loads only for the callers that need it
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import update_config, validate

    cfg = read_yaml_mapping(base)
    configfiles = [configfile] if isinstance(configfile, (str, Path)) else list(configfile or [])
    for path in configfiles:
        update_config(cfg, read_yaml_mapping(path))
    if overrides:
        update_config(cfg, copy.deepcopy(dict(overrides)))
    drop_unset_variants(cfg)
    try:
        validate(cfg, str(schema), set_default=True)
    except WorkflowError as exc:  # wraps the jsonschema error: name the key and the problem
        cause = exc.__context__ if isinstance(exc.__context__, jsonschema.ValidationError) else None
        detail = (
            f"{'.'.join(map(str, cause.absolute_path)) or 'top level'}: {cause.message}"
            if cause
            else str(exc).splitlines()[0]
        )
        where = ", ".join(map(str, configfiles)) or base
        raise ConfigError(f"{where}: invalid config: {detail}") from None
    return cfg

"""A job's config is what its rule declares: slices of the config, and a record of what a job reads.

Snakemake reruns a job when one of its rule's ``params`` changes. A job that read a config key its
rule does not declare would keep a stale result when that key changes. So a rule declares the
config paths its job reads (``config_slice``, used by ``rules/common.smk``), the job receives only
that slice (``params.config``, handed over by ``core.rulekit.job_config``), and a reading of a key
outside it is an error at once (a ``KeyError``) or, for a ``.get`` with a default, a read that the
recording below shows.

``TrackedConfig`` is a ``dict`` that notes every key path a job reads: a leaf value taken
(``cfg["training"]["lr"]``), a key tested or missed (``"x" in cfg``, ``cfg.get("x", 1)``) and a
section iterated or copied whole (``for v in cfg["variants"]``, ``dict(cfg["flow"])``,
``json.dumps``). Taking the root whole (to log the job's config) reads only what was declared, and
``untracked`` copies a config for logging without noting reads. Taking a sub-section to index into it is not a read of the whole section. The tiny
workflow test records every job's reads (``ULTRASODM_RECORD_CONFIG_READS``) and checks each is
covered by its rule's declared paths (``uncovered_reads``).
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Iterable

Recorder = Callable[[str], None]


def join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def covers(declared: str, read: str) -> bool:
    """Whether a declared path (``"training.predict"``) covers a read path (``"training.predict.stride"``)."""
    return read == declared or read.startswith(declared + ".")


def _visible(read: str, paths: list[str]) -> bool:
    """Whether the declared ``paths`` let a job see ``read``: the most specific path covering it
    decides (``"training", "-training.predict", "training.predict.window"``: the window, not the stride)."""
    best = max((p for p in paths if covers(p.lstrip("-"), read)), key=lambda p: len(p.lstrip("-")), default=None)
    return best is not None and not best.startswith("-")


def uncovered_reads(reads: Iterable[str], paths: Iterable[str]) -> list[str]:
    """The reads that the declared ``paths`` do not cover, sorted.

    A path ``-P`` excludes P (and what is under it) from a declared section, and a more specific
    path puts a key back. A read the most specific path hides is not covered; taking a declared
    section whole that holds an excluded key is (the job only sees the section without it, so
    excluding P says its result does not depend on P).
    """
    paths = list(paths)
    included = [p for p in paths if not p.startswith("-")]
    excluded = [p[1:] for p in paths if p.startswith("-")]

    def covered(read: str) -> bool:
        if _visible(read, paths):
            return True
        # a declared section taken whole that holds an excluded key: the job sees it without the key
        return any(covers(p, read) for p in included) and any(covers(read, x) for x in excluded)

    return sorted({r for r in reads if not covered(r)})


def declare(config: dict, paths: Iterable[str]) -> dict:
    """A rule's ``params.config``: the declared ``paths`` and the config slice that holds them (see
    ``uncovered_reads`` for ``-P``). Its job reads only ``values``."""
    paths = list(paths)
    included = [p for p in paths if not p.startswith("-")]
    values = config_slice(config, included)
    for path in (p[1:] for p in paths if p.startswith("-")):
        *parents, last = path.split(".")
        node = values
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(last, None)
    # the keys put back under an excluded section
    _merge_into(values, config_slice(config, [p for p in included if _visible(p, paths) and _hidden_above(p, paths)]))
    return {"paths": paths, "values": values}


def declarer(config: dict) -> Callable[..., Any]:
    """The ``declare(*paths)`` of the rule files (``rules/common.smk``): a rule's ``params.config``
    of these paths of ``config``; a path with a ``{wildcard}`` gives a params function that fills it
    from each job's wildcards."""

    def declare_paths(*paths: str):
        if any("{" in p for p in paths):
            return lambda wildcards: declare(config, [p.format(**dict(wildcards.items())) for p in paths])
        return declare(config, paths)

    return declare_paths


def _hidden_above(path: str, paths: list[str]) -> bool:
    return any(p.startswith("-") and covers(p[1:], path) and p[1:] != path for p in paths)


def _merge_into(target: dict, extra: dict) -> None:
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            _merge_into(target[key], value)
        else:
            target[key] = value


def config_slice(config: dict, paths: Iterable[str]) -> dict:
    """The nested part of ``config`` that holds exactly ``paths`` (dotted, e.g. ``"variants.flow"``).

    A path whose key is missing is left out (its absence is what the job sees, as in the full config);
    a path through a value that is not a mapping is a ``KeyError`` naming it.
    """
    out: dict = {}
    for path in paths:
        keys = path.split(".")
        node, target = config, out
        for i, key in enumerate(keys):
            if not isinstance(node, dict):
                raise KeyError(f"config path {path!r}: {'.'.join(keys[:i])} is not a mapping")
            if key not in node:
                break
            if i == len(keys) - 1:
                target[key] = copy.deepcopy(node[key])
            else:
                target = target.setdefault(key, {})
                node = node[key]
    return out


class TrackedConfig(dict):
    """A config (section) that reports each key path read to ``record`` (see the module docstring)."""

    def __init__(self, data: dict, record: Recorder, path: str = ""):
        super().__init__(data)
        self._record, self._path = record, path

    def _wrap(self, key: Any, value: Any) -> Any:
        path = join(self._path, key)
        if isinstance(value, dict):
            return TrackedConfig(value, self._record, path)
        if isinstance(value, list) and any(isinstance(v, dict) for v in value):
            self._record(path)
            return [
                TrackedConfig(v, self._record, f"{path}.{i}") if isinstance(v, dict) else v for i, v in enumerate(value)
            ]
        self._record(path)
        return value

    def _whole(self) -> None:
        # The root holds only the declared paths, so taking it whole (to log or hash the job's
        # config) reads nothing undeclared; a section taken whole is a read of all of it.
        if self._path:
            self._record(self._path)

    def __getitem__(self, key):
        if not super().__contains__(key):
            self._record(join(self._path, key))
        return self._wrap(key, super().__getitem__(key))

    def get(self, key, default=None):
        if not super().__contains__(key):
            self._record(join(self._path, key))
            return default
        return self._wrap(key, super().__getitem__(key))

    def __contains__(self, key) -> bool:
        self._record(join(self._path, key))
        return super().__contains__(key)

    def __iter__(self):
        self._whole()
        return super().__iter__()

    def keys(self):
        self._whole()
        return super().keys()

    def items(self):
        self._whole()
        return [(k, self._wrap(k, v)) for k, v in super().items()]

    def values(self):
        return [v for _, v in self.items()]

    def __bool__(self) -> bool:
        # ``cfg.get("variants") or {}``: a declared section is non-empty in its slice exactly when
        # it is in the full config, so its truth reads nothing more
        return super().__len__() > 0

    def __len__(self) -> int:
        self._whole()
        return super().__len__()

    def __eq__(self, other) -> bool:
        self._whole()
        return super().__eq__(other)

    __hash__ = None

    def plain(self) -> dict:
        """A plain-dict deep copy (reads the whole section)."""
        self._whole()
        return copy.deepcopy(dict(super().items()))

    def __reduce__(self):
        return (dict, (self.plain(),))

    def __deepcopy__(self, memo):
        return self.plain()

    def __copy__(self):
        return self.plain()


def untracked(cfg: Any) -> Any:
    """A plain deep copy of a (tracked) config, noting no reads: for logging a job's whole config."""
    if isinstance(cfg, TrackedConfig):
        return copy.deepcopy(dict(dict.items(cfg)))
    return cfg


def reads_key(reads: Iterable[str], paths: Iterable[str], key: str) -> bool:
    """Whether a job with these recorded ``reads`` (and declared ``paths``) read config ``key``:
    the key itself, something under it, or a section holding it taken whole (unless ``-`` excluded)."""
    if uncovered_reads([key], paths):  # not declared, or excluded: the job cannot see it
        return False
    return any(covers(r, key) or covers(key, r) for r in reads)

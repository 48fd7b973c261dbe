"""Console script ``ultrasodm`` with one subcommand per task (``ultrasodm validate ROOT`` ...).

Adding a subcommand: write ``add_arguments(parser)`` and ``main(args) -> int`` in its module and add
one line to ``SUBCOMMANDS``. Bad data or config (DataError / ConfigError) is printed as one line per
problem and exits with status 1, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ultrasodm.core.errors import ConfigError, DataError

# name -> (module, one-line help); the module provides add_arguments(parser) and main(args) -> int
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "validate": ("ultrasodm.data.validate", "check every file of a TUS-REC dataset root"),
    "predict": ("ultrasodm.submission.apply", "apply a trained checkpoint to the scans of a TUS-REC dataset root"),
    "export": ("ultrasodm.submission.export", "write predictions as TUS-REC submission DDFs (GP, GL, LP, LL)"),
    "score": ("ultrasodm.submission.score", "TUS-REC metrics and scores of exported DDFs against a dataset root"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """All subcommands are listed; only ``command``'s module is imported (so ``validate`` does not
    pay for torch, and one stage's broken import cannot break the others' subcommands)."""
    parser = argparse.ArgumentParser(prog="ultrasodm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in SUBCOMMANDS else None).parse_args(argv)
    try:
        return int(args._module.main(args) or 0)
    except (DataError, ConfigError) as exc:
        for line in str(exc).splitlines():
            print(line, file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

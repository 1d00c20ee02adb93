"""``itire config``: check a configuration file, or print the JSON Schema of the configuration.

``itire config check FILE`` validates the file as ``itire run`` would at start-up (every
section, the tire files, the DBC mapping) and prints ``FILE: OK`` (exit 0) or every error, one
line each with its key path (exit 2). ``itire config schema`` prints the JSON Schema
(draft 2020-12) of the YAML, for an editor: e.g. with the YAML language server, a first line
``# yaml-language-server: $schema=itire.schema.json`` in the configuration.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "config",
        help="check a configuration file or print its JSON Schema",
        description="itire config: check a configuration file, or print its JSON Schema.",
    )
    sub = p.add_subparsers(dest="config_command", metavar="ACTION", help="check | schema")
    sub.required = True
    c = sub.add_parser("check", help="validate a configuration file (every error at once)")
    c.add_argument("file", type=Path, metavar="FILE", help="the configuration YAML")
    c.set_defaults(func=check)
    s = sub.add_parser("schema", help="print the JSON Schema of the configuration (--for: other files)")
    s.add_argument(
        "--for", dest="kind", choices=SCHEMAS, default="config",
        help="which file: the configuration (default), a simulator scenario or a tire file",
    )  # fmt: skip
    s.add_argument("--out", type=Path, metavar="FILE", help="write it to FILE instead of stdout")
    s.set_defaults(func=schema)


def check(args: argparse.Namespace) -> int:
    from itire.config import load_config
    from itire.errors import ConfigError

    try:
        load_config(args.file)
    except ConfigError as exc:
        for line in str(exc).splitlines():
            print(line, file=sys.stderr)
        return 2
    print(f"{args.file}: OK")
    return 0


SCHEMAS = ("config", "scenario", "tire")


def schema_document(kind: str = "config") -> dict:
    """The JSON Schema of a configuration file (``kind`` ``config``), a scenario or a tire file."""
    if kind == "config":
        from itire.config import config_model

        doc = config_model().model_json_schema()
    elif kind == "scenario":
        from itire.simulator.scenario import ScenarioSpec

        doc = ScenarioSpec.model_json_schema()
    else:
        from itire.schema import json_schema
        from itire.tire import TireParams

        doc = json_schema(TireParams)
    doc["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return doc


def schema(args: argparse.Namespace) -> int:
    text = json.dumps(schema_document(args.kind), indent=1) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    from itire.cli._paths import check_output_file

    check_output_file(args.out)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    try:
        tmp.write_text(text)
        tmp.replace(args.out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    print(f"wrote {args.out}", file=sys.stderr)
    return 0

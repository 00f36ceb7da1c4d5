"""Write (or check) the JSON Schemas of the wire messages in ``schemas/json/``.

Run ``python -m schemas.export`` after changing :mod:`schemas.messages`, and commit the result;
``python -m schemas.export --check`` exits 1 when the committed files are stale (a test runs it).
The JSON Schemas describe the msgpack map of each message; fields of type ``string`` with
``format: binary`` are msgpack ``bin`` values whose layout is given in their description.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from schemas.messages import ENCODING_SCHEMA, MESSAGE_TYPES, SCHEMA_VERSION

log = logging.getLogger(__name__)

JSON_DIR = Path(__file__).with_name("json")


def render() -> dict[str, str]:
    """Return ``{file name: JSON text}`` for every message type."""
    out: dict[str, str] = {}
    for tag, model in MESSAGE_TYPES.items():
        schema = model.model_json_schema()
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        schema["$id"] = f"urn:aemot:schema:v{SCHEMA_VERSION}:{tag}"
        schema["x-aemot-encoding"] = f"application/msgpack;{ENCODING_SCHEMA[tag]}"
        out[f"{tag}.schema.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return out


def main(argv: list[str] | None = None) -> int:
    """Write the files, or with ``--check`` compare them; return the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    files = render()
    stale = []
    for name, text in files.items():
        path = JSON_DIR / name
        if check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
        else:
            JSON_DIR.mkdir(exist_ok=True)
            path.write_text(text, encoding="utf-8")
    if stale:
        sys.stderr.write(f"stale JSON Schemas {stale}: run python -m schemas.export\n")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

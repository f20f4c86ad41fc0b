"""TOML files that are either a built-in of a package or a user's path (aircraft, log maps)."""
from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(spec, package: str, folder: str, builtins, error, what: str) -> tuple[dict, str, bytes]:
    """The table of a built-in TOML file (``<package>/<folder>/<spec>.toml``) or of the file at path ``spec``.

    Returns ``(table, source, raw bytes)``, ``source`` being the file's name.  A missing file
    raises ``error("<file>", message, spec)``, a file that is not UTF-8 TOML
    ``error("<toml>", message, source)``; ``what`` names the kind of file in the message.
    """
    spec_str = str(spec)
    if spec_str in builtins:
        data_bytes = resources.files(package).joinpath(folder, f"{spec_str}.toml").read_bytes()
        source = f"{spec_str}.toml"
    else:
        path = Path(spec_str)
        if not path.is_file():
            raise error("<file>", f"no such {what} file or built-in (built-ins: {', '.join(builtins)})", spec_str)
        data_bytes, source = path.read_bytes(), path.name
    try:
        return tomllib.loads(data_bytes.decode("utf-8")), source, data_bytes
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error("<toml>", f"not valid TOML: {exc}", source) from None

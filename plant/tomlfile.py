"""A project file named by a name from a folder of the package or by a path, and read as TOML: the
one way cases, scenarios and area configurations are found and read."""
from __future__ import annotations

import tomllib
from pathlib import Path


def resolve_named(name_or_path: str | Path, folder: Path, what: str, error: type,
                  suffixes: tuple[str, ...] = (".toml",)) -> Path:
    """``name_or_path`` as an existing file with one of ``suffixes``, else ``folder/<name>.toml``;
    ``error`` (a GridMPCError) names ``what`` was looked for and lists the names the folder has."""
    p = Path(name_or_path)
    if p.suffix in suffixes and p.is_file():
        return p
    cand = folder / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    known = sorted(q.stem for q in folder.glob("*.toml"))
    raise error(f"{what} '{name_or_path}' not found: not a {' or '.join(suffixes)} file, and not one of "
                f"{', '.join(known)}")


def read_toml(path: Path, error: type) -> dict:
    """The TOML document at ``path``; ``error`` (a GridMPCError) if it cannot be read or parsed."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{Path(path).name}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{Path(path).name}: cannot read: {exc}") from None

"""Reading and writing files: text input in UTF-8 with one-line errors, TOML, strict JSON, output
paths checked before any work, and the files of one command written as a unit.

Output as a unit (:class:`OutputUnit`): a command writes its files into a hidden staging
directory inside the output directory, then moves them into place and writes its manifest
(``<unit>_manifest.json``: every file with its size and SHA-256) last. Before the move the old
manifest is removed, so a directory with a manifest holds exactly the files it lists, from one
run; files that the previous manifest listed and this run did not write (another scheme's, say)
are removed. A run that fails or is interrupted removes its staging directory; one that was
killed leaves it behind, and the next command that writes there removes it. Readers never see
a half-written file.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import tomllib
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from offroad_mpc import __version__
from offroad_mpc.core.errors import InputError, input_error_from_validation

# ---------------------------------------------------------------- text input

_BYTE_ORDER_MARKS = (
    (b"\x00\x00\xfe\xff", "UTF-32 (big-endian)"),
    (b"\xff\xfe\x00\x00", "UTF-32 (little-endian)"),
    (b"\xfe\xff", "UTF-16 (big-endian)"),
    (b"\xff\xfe", "UTF-16 (little-endian)"),
)


def decode_text(raw: bytes, where: str) -> str:
    """UTF-8 text of a file's bytes (a UTF-8 byte-order mark is dropped); any other encoding is
    one :class:`InputError` that starts with ``where``."""
    for mark, encoding in _BYTE_ORDER_MARKS:
        if raw.startswith(mark):
            raise InputError(f"{where}: the file is {encoding} text; save it as UTF-8")
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    if b"\x00" in raw[:4096]:
        raise InputError(f"{where}: the file has NUL bytes (UTF-16 or binary?); save it as UTF-8 text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(
            f"{where}: not UTF-8 text (byte 0x{raw[error.start]:02x} at offset {error.start}); save it as UTF-8"
        ) from None


def read_bytes(path: str | Path, where: str) -> bytes:
    """The bytes of a file; a missing, unreadable or directory path is one :class:`InputError`."""
    file = Path(path)
    if file.is_dir():
        raise InputError(f"{where}: is a directory, not a file")
    try:
        return file.read_bytes()
    except OSError as error:
        raise InputError(f"{where}: cannot read ({error.strerror or error})") from None


def read_text(path: str | Path, where: str) -> str:
    """The UTF-8 text of a file (with or without a byte-order mark), errors as :func:`decode_text`."""
    return decode_text(read_bytes(path, where), where)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file; an unreadable, non-UTF-8 or malformed file is one :class:`InputError` naming ``what``."""
    file = Path(path)
    text = read_text(file, f"{what} {file}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"{what} {file}: not valid TOML ({error})") from None


Model = TypeVar("Model", bound=BaseModel)


def load_toml_model(model: type[Model], path: str | Path, what: str, section: str = "", **extra: Any) -> Model:
    """Read a TOML file into ``model`` (from its ``[section]`` table when it has one).

    With a ``section``, the file holds that table and nothing else (other tables are refused, the
    known one named). Errors are one :class:`InputError` naming ``what``, the file and the field
    (``section.field``).
    """
    file = Path(path)
    data = read_toml(file, what)
    if section:
        if section in data:
            others = [key for key in data if key != section]
            if others:
                raise InputError(f"{what} {file}: unknown table or key {others[0]!r}; the file holds a [{section}] table")
            data = data[section]
            if not isinstance(data, dict):
                raise InputError(f"{what} {file}: {section} must be a table")
    try:
        return model(**data, **extra)
    except ValidationError as error:
        raise InputError(f"{what} {file}: {input_error_from_validation(error, model, prefix=section)}") from None


# ---------------------------------------------------------------- JSON


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def strict_json(value: Any, indent: int | None = 2) -> str:
    """JSON text of ``value`` with numpy scalars and arrays converted; NaN or infinity is an error
    (``ValueError``), so no file ever holds the non-standard ``NaN`` token."""
    separators = None if indent is not None else (",", ":")
    return json.dumps(value, indent=indent, default=_json_default, allow_nan=False, separators=separators)


def _refuse_constant(token: str) -> Any:
    raise ValueError(f"non-standard JSON token {token}")


def parse_strict_json(text: str) -> Any:
    """Parse JSON, refusing the non-standard ``NaN``, ``Infinity`` and ``-Infinity`` tokens (``ValueError``)."""
    return json.loads(text, parse_constant=_refuse_constant)


# ---------------------------------------------------------------- output


def atomic_write_text(path: Path, text: str) -> Path:
    """Write a file so that readers never see it half-written (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output_directory(path: str | Path, option: str = "--output") -> Path:
    """Check, before any work, that ``path`` is or can be made a directory this process can write in.

    Nothing is left behind: the probe is a temporary directory removed at once.

    Raises
    ------
    InputError
        ``path`` (or a parent) is a file, or the nearest existing directory cannot be written.
    """
    directory = Path(path)
    if directory.exists() and not directory.is_dir():
        raise InputError(f"{option} {directory}: exists and is not a directory; give a directory")
    existing = _nearest_existing(directory)
    if not existing.is_dir():
        raise InputError(f"{option} {directory}: {existing} is a file, not a directory")
    try:
        probe = tempfile.mkdtemp(prefix=".offroad-mpc-probe-", dir=existing)
        os.rmdir(probe)
    except OSError as error:
        raise InputError(f"{option} {directory}: cannot write in {existing} ({error.strerror or error})") from None
    return directory


def check_output_file(path: str | Path, option: str = "--output") -> Path:
    """Check, before any work, that the file ``path`` can be written (its directory made)."""
    file = Path(path)
    if file.is_dir():
        raise InputError(f"{option} {file}: is a directory; give a file name")
    if file.name in ("", ".", ".."):
        raise InputError(f"{option} {file}: give a file name")
    check_output_directory(file.parent if str(file.parent) else Path("."), option)
    return file


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


STAGING_MARK = ".partial-"
"""Staging directories are named ``.<unit>.partial-<pid>``."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(directory: Path) -> list[Path]:
    """Remove the staging directories that killed processes left in ``directory``; return them."""
    removed = []
    if not directory.is_dir():
        return removed
    for entry in directory.iterdir():
        name = entry.name
        if not (name.startswith(".") and STAGING_MARK in name and entry.is_dir()):
            continue
        pid_text = name.rsplit(STAGING_MARK, 1)[1]
        if pid_text.isdigit() and int(pid_text) != os.getpid() and not _alive(int(pid_text)):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


class OutputUnit:
    """The files one command writes into ``directory``, committed together (see the module text).

    Usage::

        with OutputUnit(Path("results"), "run") as unit:
            atomic_write_text(unit.path("summary.json"), text)
            unit.commit()

    Parameters
    ----------
    directory
        Output directory (made if missing; checked writable on entry).
    unit
        Name of the unit (the command): the manifest is ``<unit>_manifest.json``.
    option
        The option that named the directory, for error messages.
    """

    def __init__(self, directory: str | Path, unit: str, option: str = "--output") -> None:
        self.directory = Path(directory)
        self.unit = unit
        self.option = option
        self.staging = self.directory / f".{unit}{STAGING_MARK}{os.getpid()}"
        self.committed: list[str] = []
        self._open = False

    @property
    def manifest_path(self) -> Path:
        return self.directory / f"{self.unit}_manifest.json"

    def __enter__(self) -> "OutputUnit":
        check_output_directory(self.directory, self.option)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            remove_stale_staging(self.directory)
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging.mkdir()
        except OSError as error:
            raise InputError(f"{self.option} {self.directory}: cannot write there ({error.strerror or error})") from None
        self._open = True
        return self

    def path(self, name: str) -> Path:
        """Where to write the file ``name`` (inside the staging directory until the commit)."""
        if not self._open:
            raise RuntimeError("OutputUnit.path() outside its with-block")
        return self.staging / name

    def _previous(self) -> dict[str, dict[str, Any]]:
        try:
            record = parse_strict_json(self.manifest_path.read_text(encoding="utf-8"))
            files = record.get("files", {}) if isinstance(record, dict) else {}
            return {name: entry for name, entry in files.items() if isinstance(entry, dict)}
        except (OSError, ValueError, AttributeError):
            return {}

    def commit(self, details: dict[str, Any] | None = None) -> list[Path]:
        """Move the staged files into place, remove the previous run's files this one did not
        write, and write the manifest last; return the paths of the files."""
        names = sorted(entry.name for entry in self.staging.iterdir()
                       if entry.is_file() and not entry.name.startswith("."))
        files = {name: {"bytes": (self.staging / name).stat().st_size, "sha256": _sha256(self.staging / name)}
                 for name in names}
        previous = self._previous()
        self.manifest_path.unlink(missing_ok=True)
        for name in names:
            os.replace(self.staging / name, self.directory / name)
        for name, entry in previous.items():
            stale = self.directory / name
            if name not in files and Path(name).name == name and stale.is_file():
                try:
                    if _sha256(stale) == entry.get("sha256"):
                        stale.unlink()
                except OSError:
                    pass
        manifest = {
            "unit": self.unit,
            "complete": True,
            "files": files,
            "generated": {"tool": "offroad-mpc", "version": __version__,
                          "utc": datetime.now(timezone.utc).isoformat(timespec="seconds")},
            **(details or {}),
        }
        atomic_write_text(self.manifest_path, strict_json(manifest) + "\n")
        shutil.rmtree(self.staging, ignore_errors=True)
        self.committed = names
        self._open = False
        return [self.directory / name for name in names]

    def __exit__(self, *exc: object) -> None:
        self._open = False
        shutil.rmtree(self.staging, ignore_errors=True)

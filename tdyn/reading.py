"""Input files (docs/model.md section 8.1): every file tdyn reads goes through these readers, so a file
that cannot be used stops the job with one line naming the file and the cause, whatever the command.

- `read_bytes`: regular files only (a folder, a device or a pipe is refused), within the memory limit
  (tdyn.limits), unreadable files named with the reason;
- `read_text`: UTF-8; a UTF-8 byte-order mark is accepted and dropped, UTF-16 / UTF-32 text and binary
  files are named as such;
- `read_toml`, `read_json`: parse errors with their position, nesting too deep, numbers of more
  digits than Python converts;
- `read_csv`: comma-separated rows under a header; a file separated by ';' or tabs is named so;
- `status`, `kind`: what a path names, with names the system refuses (a NUL character, too long) refused;
- `inside`: a path named inside a file (a dataset's run file) that must stay inside its folder: no
  absolute path, no '..', no symlink that leads out;
- `finite_float`: a TOML or JSON number as a finite float, or why it is not one.

Every refusal is `error(detail)`: ParamError by default, or a subclass the caller passes (DatasetError,
SynthError), so the command line prints it as one line with exit status 2.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import stat
import tomllib
from pathlib import Path, PurePath

from tdyn import limits
from tdyn.params import ParamError

# Byte-order marks of encodings that are not UTF-8.
FOREIGN_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
                (b"\xfe\xff", "UTF-16"))
UTF8_BOM = b"\xef\xbb\xbf"
SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "vertical bars"}


class NotANumber(ValueError):
    """finite_float's refusal: the reason, e.g. "is not a number"."""


def number_text(value) -> str:
    """A value for a message: long integers shortened to their first and last digits and their length,
    long strings to their start and length."""
    if isinstance(value, int) and not isinstance(value, bool):
        digits = str(abs(value)) if value.bit_length() < 14000 else ""
        if not digits or len(digits) > 20:
            n = f"{len(digits)} digits" if digits else "more than 4000 digits"
            return f"{'-' if value < 0 else ''}{digits[:4]}...{digits[-2:]} ({n})"
    if isinstance(value, str) and len(value) > 60:
        return f"{value[:40]!r}... ({len(value)} characters)"
    return repr(value)


def finite_float(value) -> float:
    """A TOML or JSON number as a finite float; NotANumber naming why not (not a number, too large for a
    float, NaN or infinite)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise NotANumber("is not a number")
    try:
        v = float(value)
    except OverflowError:
        raise NotANumber("does not fit a float (largest about 1.8e308)") from None
    if not math.isfinite(v):
        raise NotANumber("is not finite")
    return v


def shown(path) -> str:
    """A path for a message, long ones cut."""
    text = str(path)
    return text if len(text) <= 200 else f"{text[:100]}...{text[-40:]} ({len(text)} characters)"


def status(path, error=ParamError) -> os.stat_result | None:
    """os.stat(path) (symlinks followed), None where nothing is there; error for a name the system
    refuses (a NUL character, too long) or cannot look up."""
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except ValueError:
        raise error(f"{shown(path)}: not a valid path (it holds a NUL character)") from None
    except OSError as err:
        raise error(f"{shown(path)}: {err.strerror}") from None


def kind(path, error=ParamError) -> str:
    """"file", "folder", "other" (a device, pipe or socket) or "missing" (see status)."""
    st = status(path, error)
    if st is None:
        return "missing"
    return "folder" if stat.S_ISDIR(st.st_mode) else "file" if stat.S_ISREG(st.st_mode) else "other"


def read_bytes(path: str | Path, what: str = "", error=ParamError) -> bytes:
    """The bytes of a regular file (`what` says what the file should be, for the messages)."""
    path = Path(path)
    st = status(path, error)
    if st is None:
        raise error(f"{shown(path)}: no such file{f' ({what})' if what else ''}")
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a folder, not a file{f' ({what})' if what else ''}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is not a regular file (a device, pipe or socket){f'; expected {what}' if what else ''}")
    limits.check_file(path, st.st_size, error)
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as err:
        raise error(f"{path}: cannot read: {err.strerror}") from None


def decode(data: bytes, where, error=ParamError) -> str:
    """UTF-8 text of data (a leading UTF-8 byte-order mark dropped); refusals name UTF-16 / UTF-32 and
    binary data."""
    for bom, name in FOREIGN_BOMS:
        if data.startswith(bom):
            raise error(f"{where}: is {name} text; save it as UTF-8")
    data = data.removeprefix(UTF8_BOM)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise error(f"{where}: is a binary file, not text (a NUL byte at offset {nul})")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{where}: is not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
                    "save it as UTF-8") from None


def read_text(path: str | Path, what: str = "", error=ParamError) -> str:
    """The UTF-8 text of a file (see decode)."""
    return decode(read_bytes(path, what, error), path, error)


def loads_toml(text: str, where, error=ParamError) -> dict:
    """A TOML document parsed; error naming `where` and the position of the first problem."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{where}: malformed TOML: {err}") from None
    except RecursionError:
        raise error(f"{where}: malformed TOML: arrays or tables nested too deeply") from None
    except ValueError as err:  # an integer of more digits than Python converts
        raise error(f"{where}: malformed TOML: {str(err).split(';')[0]}") from None


def read_toml(path: str | Path, what: str = "", error=ParamError) -> dict:
    """The mapping of a TOML file."""
    return loads_toml(read_text(path, what, error), path, error)


def read_json(path: str | Path, what: str = "", error=ParamError):
    """The value of a JSON file; a damaged or truncated file is named as such."""
    return loads_json(read_text(path, what, error), path, what, error)


def loads_json(text: str, path, what: str = "", error=ParamError):
    """The value of JSON text read from path (for the messages)."""
    if not text.strip():
        raise error(f"{path}: is empty (damaged or truncated; expected {what or 'JSON'})")
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{path}: is not valid JSON ({err.msg}: line {err.lineno}, column {err.colno}); "
                    "the file is damaged or truncated") from None
    except RecursionError:
        raise error(f"{path}: is not valid JSON (nested too deeply)") from None
    except ValueError as err:
        raise error(f"{path}: is not valid JSON ({str(err).split(';')[0]})") from None


def _rows(text: str, path, error) -> list[list[str]]:
    try:
        return [r for r in csv.reader(io.StringIO(text, newline="")) if r and any(c.strip() for c in r)]
    except csv.Error as err:
        raise error(f"{path}: malformed CSV: {err}") from None


def _separator_hint(header: list[str]) -> str:
    """Why a one-column header is one column: the separator it holds instead of commas, or ''."""
    if len(header) != 1:
        return ""
    for sep, name in SEPARATORS.items():
        if sep in header[0]:
            return name
    return ""


def read_csv(path: str | Path, what: str = "", error=ParamError) -> tuple[list[str], list[list[str]]]:
    """(header, data rows) of a comma-separated file: blank lines skipped, header names stripped and
    unique, every row as long as the header."""
    return parse_csv(read_text(path, what, error), path, error)


def parse_csv(text: str, path, error=ParamError) -> tuple[list[str], list[list[str]]]:
    """(header, data rows) of CSV text read from path (see read_csv)."""
    rows = _rows(text, path, error)
    if not rows:
        raise error(f"{path}: empty file: expected a header row and data rows")
    header = [h.strip() for h in rows[0]]
    sep = _separator_hint(header)
    if sep:
        raise error(f"{path}: the fields are separated by {sep}; tdyn reads comma-separated values "
                    "(',' between fields, '.' as the decimal point)")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise error(f"{path}: column {dup!r} appears twice")
    body = rows[1:]
    if not body:
        raise error(f"{path}: no data rows under the header")
    for i, r in enumerate(body, start=2):
        if len(r) != len(header):
            hint = " (decimal commas? tdyn reads '.' as the decimal point)" if len(r) > len(header) else ""
            raise error(f"{path}: line {i} has {len(r)} fields, the header has {len(header)}{hint}")
    return header, body


def inside(root: Path, name: str, what: str, error=ParamError) -> Path:
    """root / name for a path `name` read from a file in root (the field `what`): refused unless it is
    relative, free of '..' and, symlinks followed, still inside root."""
    rel = PurePath(name)
    if rel.is_absolute() or ".." in rel.parts:
        raise error(f"{what} = {name!r}: must be a path inside the folder {root} (no '..', no absolute path)")
    path = root / rel
    try:
        real, base = path.resolve(), root.resolve()
    except (OSError, RuntimeError, ValueError):
        raise error(f"{what} = {name!r}: cannot be resolved (a symlink loop?)") from None
    if not real.is_relative_to(base):
        raise error(f"{what} = {name!r}: leads outside the folder {root} (a symlink to {real})")
    return path

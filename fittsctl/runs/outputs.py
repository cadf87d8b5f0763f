"""Everything fittsctl puts on disk goes through here: atomic files, folder manifests, contained paths.

- A file is written under a temporary name in its final folder, flushed and renamed into place, so
  an interrupted run never leaves a half-written file. Temporary names carry the host and process
  (``.NAME.HOST.PID.RANDOM.tmp``), so a later run removes the stale ones of dead processes only.
- A write that fails (a full disk, a read-only file system, an I/O error) removes its temporary file
  and raises :class:`~fittsctl.errors.OutputError` naming the final path: one line, exit code 2.
- Every folder fittsctl writes into holds a manifest (:data:`MANIFEST_FILE`) that lists the entries
  it wrote there. ``--force`` removes exactly those, never anything else, never through a symlink.
- Every path built from user input is checked to lie inside the chosen output folder.
- A target that exists and is not a regular file (a device, a folder, a socket) is never renamed over:
  refused, or, for an output the user names (``fit --out``, ``export``, ``animate --out``), a FIFO or
  ``-`` (standard output) is written to as a stream. An output that would replace what fittsctl wrote in
  a folder being read (a trial's ``result.h5``, a sweep's ``index.csv``) is refused
  (:func:`check_not_input`).
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from fittsctl import __version__
from fittsctl.errors import ConfigError, InputError, OutputError

MANIFEST_FILE = ".fittsctl.json"
STALE_TEMPORARY_S = 24 * 3600.0
"""A temporary file of another host is stale after this long (its process cannot be checked)."""
_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:64] or "host"
_TEMPORARY = re.compile(r"^\.(?P<final>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp$")
_PLAIN_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


def _mode(full: int) -> int:
    """The mode an ordinary new file (``full`` 0o666) or folder (0o777) gets under this process's umask
    (mkstemp and mkdtemp would make them private)."""
    umask = os.umask(0)
    os.umask(umask)
    return full & ~umask


FILE_MODE = _mode(0o666)
FOLDER_MODE = _mode(0o777)


def output_error(path: Path, error: OSError) -> OutputError:
    return OutputError(f"cannot write {path}: {error.strerror or error}")


# --- atomic files --------------------------------------------------------------------------------


STANDARD_OUTPUT = "-"
"""The name of standard output as an output file (``fit --out -``, ``export --to csv SWEEP -``)."""


def is_standard_output(path: Path) -> bool:
    return str(path) == STANDARD_OUTPUT


_KINDS = {stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket",
          stat.S_IFIFO: "a FIFO", stat.S_IFDIR: "a folder"}


def _is_stream(final: Path, streams: bool) -> bool:
    """Whether ``final`` is written as a stream (``streams``: ``-`` or an existing FIFO), after refusing a
    target that exists and is not a regular file (followed through a symlink: ``/dev/stdout`` is one)."""
    if streams and is_standard_output(final):
        return True
    try:
        mode = os.stat(final).st_mode
    except FileNotFoundError:
        return False  # nothing there (or a dangling symlink, which the rename replaces)
    except OSError as error:
        raise output_error(final, error) from None
    if stat.S_ISREG(mode):
        return False
    if streams and stat.S_ISFIFO(mode):
        return True
    kind = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
    hint = "; name a file, or - for standard output" if streams else ""
    raise OutputError(f"cannot write {final}: it exists and is {kind}, which fittsctl never replaces{hint}")


def _copy_to_stream(written: Path, final: Path) -> None:
    """Copy the file ``written`` to standard output (``-``) or into the FIFO ``final``."""
    try:
        with open(written, "rb") as source:
            if is_standard_output(final):
                sys.stdout.flush()
                shutil.copyfileobj(source, sys.stdout.buffer)
                sys.stdout.buffer.flush()
            else:
                with open(final, "wb") as stream:
                    shutil.copyfileobj(source, stream)
    except BrokenPipeError:
        if not is_standard_output(final):
            raise output_error(final, BrokenPipeError(errno.EPIPE, "the reader closed the FIFO")) from None
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # a reader that had enough (| head): not an error
    except OSError as error:
        raise output_error(Path("standard output") if is_standard_output(final) else final, error) from None


@contextmanager
def atomic_path(final: Path, streams: bool = False) -> Iterator[Path]:
    """A temporary path beside ``final``; renamed onto ``final`` only if the block succeeds. An OSError
    (in the block, the flush or the rename) becomes an :class:`OutputError` naming ``final``, and so does a
    ``final`` that exists and is not a regular file. ``streams`` (an output the user named): ``-`` and a
    FIFO are written to as streams instead, once the block has written the whole file elsewhere."""
    if _is_stream(final, streams):
        try:
            with tempfile.TemporaryDirectory(prefix="fittsctl-") as scratch:
                written = Path(scratch) / ("stdout" + final.suffix if is_standard_output(final) else final.name)
                yield written
                _copy_to_stream(written, final)
        except OSError as error:  # the system's temporary folder, where the whole output is put together first
            raise output_error(Path("standard output") if is_standard_output(final) else final, error) from None
        return
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{final.name}.{_HOST}.{os.getpid()}.", suffix=".tmp", dir=final.parent)
    except OSError as error:
        raise output_error(final, error) from None
    os.close(handle)
    temporary_path = Path(temporary)
    try:
        temporary_path.chmod(FILE_MODE)
        yield temporary_path
        with open(temporary_path, "rb+") as written:
            os.fsync(written.fileno())
        _is_stream(final, False)  # again: a device or folder may have appeared there meanwhile
        os.replace(temporary_path, final)
    except OSError as error:
        raise output_error(final, error) from None
    finally:
        temporary_path.unlink(missing_ok=True)


def write_bytes_atomic(path: Path, data: bytes, streams: bool = False) -> None:
    with atomic_path(path, streams) as temporary:
        temporary.write_bytes(data)


def write_text_atomic(path: Path, text: str, streams: bool = False) -> None:
    write_bytes_atomic(path, text.encode(), streams)


def check_not_input(output: Path, inputs: Iterable[Path], option: str) -> None:
    """Refuse (:class:`ConfigError` naming ``option``) an ``output`` that is one of ``inputs``, or that would
    replace what fittsctl wrote in a folder being read (an input folder, one inside it or one holding it):
    ``export SWEEP --to csv SWEEP/index.csv`` would destroy what it reads. The rule is the manifest of the
    nearest folder above ``output`` that has one: the entry ``output`` is or lies in may not be one it
    lists (a run's ``result.h5``, a sweep's ``trials/`` and ``claims/``, the manifest itself). New files
    beside them (``SWEEP/fit.json``, ``SWEEP/figures/``, ``RUN/animation.gif``) are fine."""
    if is_standard_output(output):
        return
    target = output.resolve()
    roots = [Path(path).resolve() for path in inputs]
    if target in roots:
        raise ConfigError(option, f"{output} is what this command reads; write it elsewhere")
    folder = next((folder for folder in target.parents if (folder / MANIFEST_FILE).is_file()), None)
    if folder is None:
        return
    entry = target.relative_to(folder).parts[0]
    listed = entry == MANIFEST_FILE or entry in read_manifest(folder)
    if listed and any(folder == root or root in folder.parents or folder in root.parents for root in roots):
        raise ConfigError(
            option, f"{output} would replace or write inside {folder / entry}, which fittsctl wrote in a folder this "
            "command reads; write it elsewhere",
        )


CSV_SIGNIFICANT_DIGITS = 12
"""Numbers in CSV files are rounded to this many significant digits (far below any solver tolerance)."""


def csv_number(value: float) -> str:
    """A float for a CSV file: the shortest text that reads back as the value rounded to
    :data:`CSV_SIGNIFICANT_DIGITS` digits, so a distance of 0.1 m computed as 0.09999999999999998 is written
    ``0.1``; NaN and infinities as Python writes them (``nan``, ``inf``)."""
    return repr(float(f"{value:.{CSV_SIGNIFICANT_DIGITS}g}")) if math.isfinite(value) else str(value)


def csv_text(columns: list[str], rows: Iterable[dict]) -> str:
    """CSV text (``\\n`` line ends) of ``rows`` under ``columns``, floats by :func:`csv_number`, missing values empty."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({key: csv_number(value) if isinstance(value, float) else value for key, value in row.items()})
    return buffer.getvalue()


def is_temporary(name: str) -> bool:
    """Whether ``name`` is a temporary file of :func:`atomic_path`."""
    return _TEMPORARY.match(name) is not None


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: Path, now: float | None = None) -> list[str]:
    """Remove the temporary files in ``folder`` whose process is gone (this host) or that are older
    than :data:`STALE_TEMPORARY_S` (another host); returns their names. Live writers are left alone."""
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = _TEMPORARY.match(entry.name)
        if match is None or not entry.is_file(follow_symlinks=False):
            continue
        if match["host"] == _HOST:
            stale = not process_alive(int(match["pid"]))
        else:
            stale = now - entry.stat(follow_symlinks=False).st_mtime > STALE_TEMPORARY_S
        if stale:
            Path(entry.path).unlink(missing_ok=True)
            removed.append(entry.name)
    return removed


# --- paths ---------------------------------------------------------------------------------------


def contained(root: Path, path: Path) -> Path:
    """``path``, after checking that it lies inside ``root`` once both are resolved (symlinks too)."""
    resolved_root, resolved = root.resolve(), path.resolve()
    if resolved != resolved_root and resolved_root not in resolved.parents:
        raise ConfigError("--out", f"{path} would lie outside the output folder {root}")
    return path


def child(folder: Path, name: str) -> Path:
    """The entry ``name`` of ``folder``, checked to be a plain name (no separator, not ``.`` or ``..``)."""
    if not _PLAIN_NAME.match(name) or name in (".", "..") or len(name.encode()) > 255:
        raise ConfigError("--out", f"{name!r} is not a plain file name")
    return folder / name


def subfolder(root: Path, name: str) -> Path:
    """A folder fittsctl writes into: a plain name inside ``root``, also once symlinks are resolved."""
    return contained(root, child(root, name))


def remove_entry(path: Path) -> list[Path]:
    """Remove an entry fittsctl wrote: a file, or a symlink (never what it points to); a folder only as far
    as its own manifest says fittsctl wrote it. Returns what was kept (a user's files in such a folder,
    or a folder where fittsctl wrote a file)."""
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
        return []
    if not (path / MANIFEST_FILE).is_file():
        return [path]
    remove_owned(path)
    remaining = sorted(path.iterdir())
    if remaining:
        return remaining
    path.rmdir()
    return []


# --- manifests -----------------------------------------------------------------------------------


def _manifest(folder: Path) -> dict:
    """The manifest of ``folder`` as a mapping (empty without a readable one)."""
    try:
        document = json.loads((folder / MANIFEST_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return document if isinstance(document, dict) else {}


def read_manifest(folder: Path) -> list[str]:
    """The entries a manifest says fittsctl wrote in ``folder`` (none without a readable manifest)."""
    entries = _manifest(folder).get("entries")
    if not isinstance(entries, list):
        return []
    return [entry for entry in entries if isinstance(entry, str) and _PLAIN_NAME.match(entry) and entry not in (".", "..")]


def manifest_kind(folder: Path) -> str | None:
    """What the manifest of ``folder`` says it holds (``sweep``, ``plan``, ``mpc``...); None without one."""
    kind = _manifest(folder).get("kind")
    return kind if isinstance(kind, str) else None


def write_manifest(folder: Path, kind: str, entries: Iterable[str]) -> None:
    """Record that fittsctl writes (or wrote) ``entries`` in ``folder``, before writing them."""
    names = sorted(set(entries))
    for name in names:
        child(folder, name)
    document = {"fittsctl_version": __version__, "kind": kind, "entries": names}
    write_text_atomic(folder / MANIFEST_FILE, json.dumps(document, indent=2) + "\n")


def add_to_manifest(folder: Path, kind: str, entries: Iterable[str]) -> None:
    write_manifest(folder, kind, [*read_manifest(folder), *entries])


def remove_owned(folder: Path) -> list[Path]:
    """Remove what the manifest of ``folder`` lists, stale temporary files, and the manifest itself;
    returns the paths kept inside listed folders because fittsctl did not write them."""
    kept: list[Path] = []
    for name in read_manifest(folder):
        kept += remove_entry(child(folder, name))
    remove_stale_temporaries(folder)
    (folder / MANIFEST_FILE).unlink(missing_ok=True)
    return kept


def unowned_entries(folder: Path) -> list[str]:
    """The entries of ``folder`` that fittsctl did not write (not in its manifest, not its temporaries)."""
    owned = set(read_manifest(folder)) | {MANIFEST_FILE}
    return sorted(entry.name for entry in os.scandir(folder) if entry.name not in owned and not is_temporary(entry.name))


def make_folder(path: Path, option: str = "--out") -> None:
    """Create the folder ``path`` (and its parents) for writing; ``option`` names where it came from."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(option, f"cannot create {path}: {error.strerror}") from None
    if not os.access(path, os.W_OK):
        raise ConfigError(option, f"{path} is not writable")


def claim_folder(folder: Path, kind: str, entries: Iterable[str], force: bool) -> list[str]:
    """Make ``folder`` ready for a run that writes ``entries`` there, and record them in its manifest.

    A folder holding anything but fittsctl's stale temporary files is refused without ``force``. With
    ``force`` the entries an earlier fittsctl run recorded are removed, and everything else is kept:
    returned, so the caller can say so. An entry to be written that fittsctl did not write is refused.
    """
    entries = list(entries)
    if (folder.exists() or folder.is_symlink()) and not folder.is_dir():  # a file, or a dangling link
        raise ConfigError("--out", f"{folder} exists and is not a folder")
    kept_inside: list[Path] = []
    if folder.is_dir():
        remove_stale_temporaries(folder)
        if any(True for _ in os.scandir(folder)):
            if not force:
                raise ConfigError("--out", f"{folder} exists and is not empty; pass --force to overwrite it")
            _refuse_conflicts(folder, _staying_entries(folder), entries)  # before anything is removed
            kept_inside = remove_owned(folder)
    make_folder(folder)
    kept = unowned_entries(folder)
    _refuse_conflicts(folder, kept, entries)
    kept += sorted(str(path.relative_to(folder)) for path in kept_inside if path.parent != folder)
    write_manifest(folder, kind, entries)
    return kept


def _refuse_conflicts(folder: Path, staying: Iterable[str], entries: Iterable[str]) -> None:
    """Refuse a run whose ``entries`` include one that stays in ``folder`` because fittsctl did not write it."""
    conflicts = sorted(set(staying) & set(entries))
    if conflicts:
        raise ConfigError("--out", f"{folder / conflicts[0]} exists and was not written by fittsctl; remove or rename it first")


def _staying_entries(folder: Path) -> list[str]:
    """The entries of ``folder`` that :func:`remove_owned` would leave: those fittsctl did not write, and
    listed folders that hold something it did not write; nothing is removed."""
    listed = set(read_manifest(folder))
    return sorted(entry.name for entry in os.scandir(folder) if entry.name != MANIFEST_FILE and not is_temporary(entry.name)
                  and (entry.name not in listed or _leftovers(folder / entry.name)))


def _leftovers(path: Path) -> bool:
    """Whether :func:`remove_entry` would keep something of ``path`` (see :func:`_staying_entries`)."""
    if path.is_symlink() or not path.is_dir():
        return False
    return not (path / MANIFEST_FILE).is_file() or bool(_staying_entries(path))


@contextmanager
def undone_if_nothing_written(folder: Path) -> Iterator[None]:
    """On bad input found late (IPOPT refusing an option at the first solve) or Ctrl-C, leave no trace of
    a run that wrote nothing yet: remove the manifest, and the folder if this run created it."""
    existed = folder.exists()
    try:
        yield
    except (InputError, KeyboardInterrupt):
        try:
            if {entry.name for entry in os.scandir(folder)} <= {MANIFEST_FILE}:
                (folder / MANIFEST_FILE).unlink(missing_ok=True)
                if not existed:
                    folder.rmdir()
        except OSError:
            pass
        raise


def write_folder_atomic(folder: Path, write: Callable[[Path], None], force: bool = False, option: str = "--out") -> None:
    """Write a whole folder at once: ``write`` fills a temporary folder beside ``folder``, which then takes its
    place, so that no half-written folder is ever seen. An existing ``folder`` is replaced only with ``force``."""
    if folder.exists() and not force:
        raise ConfigError(option, f"{folder} exists; use --force to replace it")
    if folder.exists() and not folder.is_dir():
        raise ConfigError(option, f"{folder} is not a folder")
    make_folder(folder.parent, option)
    try:
        temporary = Path(tempfile.mkdtemp(prefix=f".{folder.name}.{_HOST}.{os.getpid()}.", suffix=".tmp", dir=folder.parent))
    except OSError as error:
        raise output_error(folder, error) from None
    replaced = temporary.with_name(temporary.name.removesuffix(".tmp") + "_old.tmp")
    moved = False
    try:
        temporary.chmod(FOLDER_MODE)
        write(temporary)
        if folder.exists():
            os.replace(folder, replaced)
            moved = True
        os.replace(temporary, folder)
    except OSError as error:
        if moved and not folder.exists():
            os.replace(replaced, folder)  # the old folder stays where it was
        raise output_error(folder, error) from None
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
        if folder.exists():
            shutil.rmtree(replaced, ignore_errors=True)

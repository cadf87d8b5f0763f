"""CasADi functions compiled to C once and cached on disk, shared by every process that needs them.

A set of functions is compiled into ``<cache>/<name>-<hash>.so``. The hash is of a key that determines
their code (what they are generated from), this module's source, the compiler, its target, its flags and
CasADi's version; on a hit nothing is generated (building and generating the plan's derivative functions
takes about a second). The flags are ``$FITTSCTL_CFLAGS``, by default ``-O1``: on this project's NLPs it
compiles 6x faster than ``-O2`` (35 s against 204 s for the feedback plan) and the functions run as fast
(4.0 ms against 4.5 ms for its Hessian); ``-O0`` compiles in seconds and runs about half as fast, which is
what the test suite uses. The cache folder is ``$FITTSCTL_CACHE_DIR``, else ``~/.cache/fittsctl``. A
library is compiled in a temporary folder inside the cache folder and published by a hard link, so that
sweep workers and SLURM array tasks sharing the folder (NFS included) never load a half-written one and a
loaded one is never replaced; processes that miss at the same time each compile, and the first to publish
wins.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import casadi as ca

from fittsctl.errors import ConfigError

CACHE_ENV = "FITTSCTL_CACHE_DIR"
COMPILER_ENV = "CC"
FLAGS_ENV = "FITTSCTL_CFLAGS"
DEFAULT_FLAGS = "-O1"
LIBRARY_SUFFIX = ".so"
NO_COMPILER = f"no C compiler found (set ${COMPILER_ENV} or install gcc)"
STALE_COMPILE_S = 3600.0
"""A compile folder this old (s) was left by a crash: no compile takes an hour."""

logger = logging.getLogger("fittsctl")


class CompileError(RuntimeError):
    """The C compiler failed on generated code (an installation problem, not the user's input)."""


@dataclass(frozen=True)
class CompiledLibrary:
    """Where a set of functions was compiled and what it cost."""

    file_name: str
    """The library's file name in the cache folder."""
    compiled: bool
    """True if this process compiled it, False if it was found in the cache."""
    hash_time_s: float
    """Time to hash the key, s."""
    compile_time_s: float
    """On a miss, the time to build the functions, generate their C code and compile it, s (0 when found)."""
    load_time_s: float
    """Time to load the library's functions, s."""


def cache_folder() -> Path:
    """The cache folder: ``$FITTSCTL_CACHE_DIR``, else ``~/.cache/fittsctl``."""
    configured = os.environ.get(CACHE_ENV)
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "fittsctl"


@cache
def compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` (it may carry arguments, e.g. ``ccache gcc``), else ``gcc``, else ``cc``,
    found on the PATH; ``None`` without one."""
    configured = shlex.split(os.environ.get(COMPILER_ENV) or "")
    for command in ([configured] if configured else []) + [["gcc"], ["cc"]]:
        if found := shutil.which(command[0]):
            return [found, *command[1:]]
    return None


def compiler_flags() -> list[str]:
    """The optimization flags: ``$FITTSCTL_CFLAGS``, else :data:`DEFAULT_FLAGS`."""
    return shlex.split(os.environ.get(FLAGS_ENV) or DEFAULT_FLAGS)


@cache
def _compiler_identity(command: tuple[str, ...]) -> str:
    """The compiler's version and target (``--version``, ``-dumpmachine``) and this machine's platform: two
    nodes that share a cache folder but not an architecture never share a library."""
    lines = [" ".join(command), platform.machine(), sys.platform]
    for option in ("--version", "-dumpmachine"):
        try:
            result = subprocess.run([*command, option], capture_output=True, text=True, timeout=30)
            lines.append((result.stdout or result.stderr).strip().split("\n")[0])
        except (OSError, subprocess.SubprocessError):
            lines.append("")
    return "\n".join(lines)


def compile_functions(name: str, key: str, names: list[str], build: Callable[[], list[ca.Function]]) -> tuple[dict[str, ca.Function], CompiledLibrary]:
    """The functions ``names`` from the cached library of ``key``, built by ``build`` and compiled first on a
    miss. ``key`` must determine the generated code (e.g. the serialized functions it is derived from); it is
    hashed with this module's source (how code is generated and compiled), the compiler, its target, its flags
    and CasADi's version into the library's name. A library that does not load (truncated by a crash, removed
    meanwhile) is compiled again, once. Raises :class:`CompileError` when there is no C compiler or it fails."""
    command = compiler()
    if command is None:
        raise CompileError(NO_COMPILER)
    started = time.perf_counter()
    flags = compiler_flags()
    identity = (key, Path(__file__).read_text(), _compiler_identity(tuple(command)), *flags, ca.__version__)
    digest = hashlib.sha256("\n".join(identity).encode()).hexdigest()
    folder = cache_folder()
    library = folder / f"{name}-{digest[:24]}{LIBRARY_SUFFIX}"
    hash_time_s = time.perf_counter() - started

    compile_time_s, compiled = 0.0, False
    for attempt in range(2):
        if attempt or not library.exists():
            logger.info(f"compiling {name}'s derivatives to C (once, about half a minute; cached in {folder})")
            started = time.perf_counter()
            _compile([*command, *flags], _generated_code(name, names, build), library, replace=attempt > 0)
            compile_time_s, compiled = compile_time_s + time.perf_counter() - started, True
        started = time.perf_counter()
        try:
            loaded = {function_name: ca.external(function_name, str(library)) for function_name in names}
            break
        except RuntimeError as error:
            if attempt:
                raise CompileError(f"cannot load the compiled {library.name}: {str(error).strip().splitlines()[-1]}") from None
    record = CompiledLibrary(library.name, compiled, hash_time_s, compile_time_s, time.perf_counter() - started)
    return loaded, record


def compile_for_setting(setting: str, name: str, key: str, names: list[str],
                        build: Callable[[], list[ca.Function]]) -> tuple[dict[str, ca.Function] | None, CompiledLibrary | None, str]:
    """:func:`compile_functions` under a ``solver.compile`` setting: ``(functions, library, "")``, or ``(None,
    None, why)`` for the virtual machine: ``never``; ``auto`` without a C compiler or when it fails (said once
    per process); ``always`` raises :class:`ConfigError` instead."""
    if setting == "never":
        return None, None, "solver.compile never"
    try:
        loaded, library = compile_functions(name, key, names, build)
    except CompileError as error:
        return None, None, _without_compilation(setting, error)
    return loaded, library, ""


def compiler_missing(setting: str) -> str | None:
    """``None`` when a C compiler is found; else why the virtual machine runs (``auto``, said once per process),
    or :class:`ConfigError` (``always``)."""
    return None if compiler() is not None else _without_compilation(setting, CompileError(NO_COMPILER))


def _without_compilation(setting: str, error: CompileError) -> str:
    """The one rule for a compile that cannot happen: ``always`` refuses it, ``auto`` says so once."""
    if setting == "always":
        raise ConfigError("solver", f"always, but {error}", key="compile") from None
    note_once(f"fittsctl: {error}: the NLP runs in CasADi's virtual machine (slower, same results)")
    return str(error)


def _generated_code(name: str, names: list[str], build: Callable[[], list[ca.Function]]) -> str:
    generator = ca.CodeGenerator(name.replace("-", "_"), {"with_header": False})
    functions = build()
    if sorted(function.name() for function in functions) != sorted(names):
        raise ValueError(f"built {[function.name() for function in functions]}, expected {names}")
    for function in functions:
        generator.add(function)
    return generator.dump()


def _compile(command: list[str], code: str, library: Path, replace: bool = False) -> None:
    """Compile ``code`` into ``library`` in a temporary folder beside it, then publish it by a hard link, which
    never replaces a library that another process (another node, over NFS) may have loaded: if one appeared
    meanwhile, it is the same code and is kept. ``replace``: the library there is broken, replace it."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=".compiling-") as scratch:
            source, built = Path(scratch) / "code.c", Path(scratch) / library.name
            source.write_text(code)
            try:
                result = subprocess.run([*command, "-shared", "-fPIC", str(source), "-o", str(built)],
                                        capture_output=True, text=True)
            except OSError as error:
                raise CompileError(f"cannot run the C compiler {command[0]}: {error.strerror or error}") from None
            if result.returncode != 0:
                errors = [line for line in result.stderr.splitlines() if "error" in line] or result.stderr.strip().splitlines()
                raise CompileError(f"{Path(command[0]).name} failed on the generated code: {errors[0] if errors else result.returncode}")
            with open(built, "rb") as handle:
                os.fsync(handle.fileno())
            if replace:
                os.replace(built, library)
                return
            try:
                os.link(built, library)
            except FileExistsError:
                pass
            except OSError:  # a file system without hard links
                os.replace(built, library)
    except OSError as error:
        raise CompileError(f"cannot write the compile cache {library.parent}: {error.strerror or error}") from None


@dataclass(frozen=True)
class CacheContents:
    """What the cache folder holds."""

    folder: Path
    libraries: tuple[Path, ...]

    @property
    def size_bytes(self) -> int:
        return sum(library.stat().st_size for library in self.libraries if library.exists())


def cache_contents() -> CacheContents:
    """The libraries in the cache folder (none if it does not exist)."""
    folder = cache_folder()
    libraries = tuple(sorted(folder.glob(f"*{LIBRARY_SUFFIX}"))) if folder.is_dir() else ()
    return CacheContents(folder, libraries)


def clear_cache() -> int:
    """Remove the cached libraries, and compile folders left by a crash (older than :data:`STALE_COMPILE_S`; a
    younger one may be a compile under way); returns how many libraries were removed. A process that has
    loaded a library keeps it; on NFS, clear a shared cache only when no sweep is running."""
    contents = cache_contents()
    for library in contents.libraries:
        library.unlink(missing_ok=True)
    if contents.folder.is_dir():
        for leftover in contents.folder.glob(".compiling-*"):
            if time.time() - leftover.stat().st_mtime > STALE_COMPILE_S:
                shutil.rmtree(leftover, ignore_errors=True)
    return len(contents.libraries)


def note_once(message: str) -> None:
    """Log ``message`` as a warning the first time it is seen in this process."""
    if message not in _noted:
        _noted.add(message)
        logger.warning(message)


_noted: set[str] = set()

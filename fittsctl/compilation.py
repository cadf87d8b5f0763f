"""CasADi functions compiled to C once and cached on disk, shared by every process that needs them.

A set of functions is compiled into ``<cache>/<name>-<hash>.so``, the hash of a key that determines their
code (what they are generated from), the compiler, its flags and CasADi's version; on a hit nothing is
generated (building and generating the plan's derivative functions takes about a second). The flags are ``$FITTSCTL_CFLAGS``, by default ``-O1``: on
this project's NLPs it compiles 6x faster than ``-O2`` (35 s against 204 s for the feedback plan) and the
functions run as fast (4.0 ms against 4.5 ms for its Hessian); ``-O0`` compiles in seconds and runs about
half as fast, which is what the test suite uses. The cache folder is ``$FITTSCTL_CACHE_DIR``, else
``~/.cache/fittsctl``. A library is compiled into a temporary file in the cache folder and renamed into
place, so that sweep workers and SLURM array tasks sharing the folder (NFS included) never load a
half-written one; processes that miss at the same time each compile, and the last rename wins.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import casadi as ca

CACHE_ENV = "FITTSCTL_CACHE_DIR"
COMPILER_ENV = "CC"
FLAGS_ENV = "FITTSCTL_CFLAGS"
DEFAULT_FLAGS = "-O1"
LIBRARY_SUFFIX = ".so"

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
    generate_time_s: float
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
def compiler() -> str | None:
    """The C compiler: ``$CC``, else ``gcc``, else ``cc``, found on the PATH; ``None`` without one."""
    for candidate in (os.environ.get(COMPILER_ENV), "gcc", "cc"):
        if candidate and (found := shutil.which(candidate)):
            return found
    return None


def compiler_flags() -> list[str]:
    """The optimization flags: ``$FITTSCTL_CFLAGS``, else :data:`DEFAULT_FLAGS`."""
    return shlex.split(os.environ.get(FLAGS_ENV) or DEFAULT_FLAGS)


@cache
def _compiler_identity(command: str) -> str:
    try:
        return subprocess.run([command, "--version"], capture_output=True, text=True, timeout=30).stdout.split("\n")[0]
    except (OSError, subprocess.SubprocessError):
        return command


def compile_functions(name: str, key: str, names: list[str], build: Callable[[], list[ca.Function]]) -> tuple[dict[str, ca.Function], CompiledLibrary]:
    """The functions ``names`` from the cached library of ``key``, built by ``build`` and compiled first on a
    miss. ``key`` must determine the generated code (e.g. the serialized functions it is derived from); it is
    hashed with the compiler, its flags and CasADi's version into the library's name. Raises
    :class:`CompileError` when there is no C compiler or it fails."""
    command = compiler()
    if command is None:
        raise CompileError(f"no C compiler found (set ${COMPILER_ENV} or install gcc)")
    started = time.perf_counter()
    flags = compiler_flags()
    digest = hashlib.sha256("\n".join((key, _compiler_identity(command), *flags, ca.__version__)).encode()).hexdigest()
    folder = cache_folder()
    library = folder / f"{name}-{digest[:24]}{LIBRARY_SUFFIX}"
    generate_time_s = time.perf_counter() - started

    compile_time_s = 0.0
    compiled = not library.exists()
    if compiled:
        logger.info(f"compiling {name}'s derivatives to C (once, about half a minute; cached in {folder})")
        started = time.perf_counter()
        generator = ca.CodeGenerator(name.replace("-", "_"), {"with_header": False})
        functions = build()
        if sorted(function.name() for function in functions) != sorted(names):
            raise ValueError(f"built {[function.name() for function in functions]}, expected {names}")
        for function in functions:
            generator.add(function)
        _compile([command, *flags], generator.dump(), library)
        compile_time_s = time.perf_counter() - started
    started = time.perf_counter()
    loaded = {function_name: ca.external(function_name, str(library)) for function_name in names}
    record = CompiledLibrary(library.name, compiled, generate_time_s, compile_time_s, time.perf_counter() - started)
    return loaded, record


def _compile(command: list[str], code: str, library: Path) -> None:
    """Compile ``code`` into ``library``, atomically: a temporary source and library in the same folder,
    then a rename."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=".compiling-") as scratch:
            source, built = Path(scratch) / "code.c", Path(scratch) / library.name
            source.write_text(code)
            result = subprocess.run(
                [*command, "-shared", "-fPIC", str(source), "-o", str(built)],
                capture_output=True, text=True,
            )
            if result.returncode != 0:
                raise CompileError(f"{Path(command[0]).name} failed: {result.stderr.strip().splitlines()[-1] if result.stderr.strip() else result.returncode}")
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
    """Remove the cached libraries and any leftover compile folders; returns how many libraries were removed."""
    contents = cache_contents()
    for library in contents.libraries:
        library.unlink(missing_ok=True)
    if contents.folder.is_dir():
        for leftover in contents.folder.glob(".compiling-*"):
            shutil.rmtree(leftover, ignore_errors=True)
    return len(contents.libraries)


def note_once(message: str) -> None:
    """Log ``message`` as a warning the first time it is seen in this process."""
    if message not in _noted:
        _noted.add(message)
        logger.warning(message)


_noted: set[str] = set()

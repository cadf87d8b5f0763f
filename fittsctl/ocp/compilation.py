"""CasADi functions compiled to C once and cached on disk, shared by every process that needs them.

A set of functions is compiled into ``<cache>/<name>-<hash>.so``. The hash is of a key that determines
their code (what they are generated from), this module's source, the compiler, its target, its flags and
CasADi's version; on a hit nothing is generated (building and generating the plan's derivative functions
takes about a second). The cache folder is ``$FITTSCTL_CACHE_DIR`` (a folder or a symbolic link to one),
else ``~/.cache/fittsctl``. The compiler is ``$CC``, trusted input (a command, run as given), else ``gcc``
or ``cc``. The flags are ``$FITTSCTL_CFLAGS``, by default ``-O1``: on this project's NLPs it compiles 6x
faster than ``-O2`` (35 s against 204 s for the feedback plan) and the functions run as fast (4.0 ms against
4.5 ms for its Hessian); ``-O0`` compiles in seconds and runs about half as fast, which is what the test
suite uses. Only optimization and target flags are taken (:data:`ALLOWED_FLAGS`); any other, or a value
that does not split, is :class:`ConfigError` (exit 2), under ``solver.compile: auto`` too.

A library is compiled in a temporary folder inside the cache folder (the compiler's temporary files there
too) and published by a hard link, so that sweep workers and SLURM array tasks sharing the folder (NFS
included) never load a half-written one and a loaded one is never replaced; processes that miss at the same
time each compile, and the first to publish wins. Beside each library a JSON record (written atomically
after it) says what it is for (formulation, N, model, Hessian, flags, created) and holds the key's digest
and the size and sha256 of the file built, hashed before it is linked into place. A library is loaded only
once verified against its record (:func:`verify_library`: a regular file, not a symbolic link, whose record
names it and this key, of the recorded size and sha256; 0.7 ms per MB, 2 ms for the feedback plan's). One
without a record, or that does not match it, is compiled again with a warning; so is a file found at the
library's name when publishing, unless it verifies against its own record (another process published first).
A full disk or quota says ``no space left in the cache folder DIR``.

A compile folder records its owner (host, process and its start time, deadline); the next compile of the same
library removes one whose owner on this host is gone (a crash, a kill, its process id reused), and waits for
one whose owner is alive rather than compiling the same code twice. The compiler runs in a process group of
its own, killed whole when the compile ends early, and dies with the process that started it, even one
killed outright (Linux: the parent-death signal). ``fittsctl cache clear`` (:func:`clear_cache`) removes only
what fittsctl recorded as its own and names what it left.

When to compile is one rule, :func:`compile_choice`, from the number of solves a run expects of the NLP:
under ``solver.compile: auto`` a run that expects fewer solves than compiling repays (a single plan) solves
on CasADi's virtual machine with the same derivative functions uncompiled (the same optimum) while the
library compiles in the background for later runs: a detached, low-priority process
(``python -m fittsctl.ocp.compilation FOLDER``, in a session of its own: the run ending, Ctrl-C or a closed
terminal leave it running) that publishes as a foreground compile does and ends itself and its compiler
after :data:`BACKGROUND_LIMIT_S` at the latest, or on SIGTERM, removing its folder. Killed outright, it
leaves its folder, never a library, and its compiler dies with it; the next compile of the same library (or
``fittsctl cache clear``) removes the folder. ``$FITTSCTL_BACKGROUND_COMPILE=0``: never in the background,
compile first instead. A run that expects more solves (a sweep, many MPC reaches, many random starts)
compiles first, saying every :data:`NOTICE_EVERY_S` seconds how long it has taken.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import hashlib
import json
import logging
import os
import platform
import re
import shlex
import shutil
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from functools import cache
from pathlib import Path

import casadi as ca

from fittsctl.errors import ConfigError

CACHE_ENV = "FITTSCTL_CACHE_DIR"
COMPILER_ENV = "CC"
FLAGS_ENV = "FITTSCTL_CFLAGS"
BACKGROUND_ENV = "FITTSCTL_BACKGROUND_COMPILE"
"""``0``: never compile in the background; a run that would compiles first instead."""
DEFAULT_FLAGS = "-O1"
ALLOWED_FLAGS = re.compile(r"-O[0-3sg]|-Ofast|-m(?:arch|tune|cpu)=[A-Za-z0-9_.+-]+|-ffast-math|-fno-math-errno|-funroll-loops"
                           r"|-fomit-frame-pointer|-g0")
"""The flags ``$FITTSCTL_CFLAGS`` may hold: optimization and target only. Others could make the compiler write or
load files elsewhere (``-o``, ``-Wl,...``, ``-fplugin=``, ``-fprofile-generate=``) or build code other than the
library's name promises."""
ALLOWED_FLAGS_TEXT = ("-O0 -O1 -O2 -O3 -Os -Og -Ofast, -march=X -mtune=X -mcpu=X (X letters, digits, _.+-), -ffast-math "
                      "-fno-math-errno -funroll-loops -fomit-frame-pointer -g0")
LIBRARY_SUFFIX = ".so"
RECORD_SUFFIX = ".json"
FAILED_SUFFIX = ".failed"
"""``<name>-<hash>.failed`` beside a library that a background compile could not build: why, and when."""
FAILED_RETRY_S = 3600.0
"""A failed background compile is not started again for this long (or until ``fittsctl cache clear``)."""
OWN_FILE = re.compile(r"^.+-[0-9a-f]{24}(\.so|\.json|\.failed)$")
"""The names of the files fittsctl writes into the cache folder: a library, its record ``<name>-<hash>.json``
(what it is for, its key, size and sha256) and a failed compile's note. A name alone proves nothing: ``cache
clear`` removes a library only if its record names it, and only a record or note of fittsctl's format."""
RECORD_LIMIT_BYTES = 1 << 20
"""A record or note larger than this is not one fittsctl wrote (they are a few hundred bytes)."""
RECORD_WAIT_S = 5.0
"""A library found without its record while a compile of it is under way is given this long (s) for the record:
its publisher writes it just after linking the library."""
RECORD_POLL_S = 0.05
SPACE_ERRNOS = {errno.ENOSPC, errno.EDQUOT}
SPACE_MESSAGES = {"No space left on device": "", "Disk quota exceeded": " (disk quota exceeded)"}
"""What a compiler says on a full disk or quota, and what fittsctl adds to its one line."""
NO_COMPILER = f"no C compiler found (set ${COMPILER_ENV} or install gcc)"
STALE_COMPILE_S = 3600.0
"""A compile folder this old (s) whose owner cannot be checked (another host, an older fittsctl) was left by a
crash: no compile takes an hour."""
NOTICE_EVERY_S = 30.0
"""A foreground compile, or the wait for one under way, says every this many seconds how long it has taken."""
BACKGROUND_LIMIT_S = 1800.0
"""A background compile ends itself (and its compiler) after this long, s, leaving nothing: the -O1 compile of
the feedback plan takes 45 s on 2 idle cores and a few minutes on a loaded machine."""
BACKGROUND_NICE = 10
"""The background compile's niceness increment: the run that started it keeps the CPU it needs."""
WAIT_POLL_S = 0.5
"""How often a process waiting for a compile under way elsewhere looks for the library, s."""
COMPILING_PREFIX = ".compiling-"
OWNER_FILE = "owner.json"
SPEC_FILE = "spec.json"
COMPILE_FIRST, IN_BACKGROUND, NOT_COMPILED = "compile first", "compile in the background", "do not compile"
"""The choices of :func:`compile_choice`."""

logger = logging.getLogger("fittsctl")


class CompileError(RuntimeError):
    """The C compiler failed on generated code (an installation problem, not the user's input)."""


class UnverifiedLibrary(CompileError):
    """A file at a library's name that is not the library fittsctl compiled there: never loaded."""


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
    background: str = ""
    """When nothing was loaded (a miss under :data:`IN_BACKGROUND`): the background compile, ``started in
    process N``, ``under way in process N`` (started earlier, by this run or another) or ``not started: why``."""


def compile_choice(setting: str, expected_solves: float, break_even_solves: float) -> str:
    """When an NLP is compiled, from ``solver.compile`` and the solves a run expects of it: the one policy.

    ``never``: :data:`NOT_COMPILED`. ``always``: :data:`COMPILE_FIRST`. ``auto``: :data:`COMPILE_FIRST` when
    ``expected_solves`` reaches ``break_even_solves`` (the formulation's measured count from which compiling
    first ends the run sooner than the virtual machine: ``Formulation.compile_break_even_solves``), else
    :data:`IN_BACKGROUND` (solve on the virtual machine; compile for later runs), unless
    ``$FITTSCTL_BACKGROUND_COMPILE`` is ``0`` (then :data:`COMPILE_FIRST`). Under both compiling choices a
    library already in the cache is simply loaded."""
    if setting == "never":
        return NOT_COMPILED
    if setting == "always" or expected_solves >= break_even_solves or not background_allowed():
        return COMPILE_FIRST
    return IN_BACKGROUND


def background_allowed() -> bool:
    """False when ``$FITTSCTL_BACKGROUND_COMPILE`` is ``0`` (or ``no``, ``false``, ``off``)."""
    return os.environ.get(BACKGROUND_ENV, "").strip().lower() not in {"0", "no", "false", "off"}


def cache_folder() -> Path:
    """The cache folder: ``$FITTSCTL_CACHE_DIR``, else ``~/.cache/fittsctl``."""
    configured = os.environ.get(CACHE_ENV)
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "fittsctl"


@cache
def compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` (it may carry arguments, e.g. ``ccache gcc``), else ``gcc``, else ``cc``,
    found on the PATH; ``None`` without one. ``$CC`` is trusted input, as for ``make``: it is a command, run as
    given, so whoever sets it chooses what runs (unlike ``$FITTSCTL_CFLAGS``, see :func:`compiler_flags`)."""
    configured = shlex.split(os.environ.get(COMPILER_ENV) or "")
    for command in ([configured] if configured else []) + [["gcc"], ["cc"]]:
        if found := shutil.which(command[0]):
            return [found, *command[1:]]
    return None


def compiler_flags() -> list[str]:
    """The optimization and target flags: ``$FITTSCTL_CFLAGS`` (split as a shell would), else
    :data:`DEFAULT_FLAGS` when unset or blank. A value that does not split, or a flag outside
    :data:`ALLOWED_FLAGS`, is :class:`ConfigError`: bad input, never a reason to run the virtual machine."""
    text = os.environ.get(FLAGS_ENV, "")
    if not text.strip():
        return [DEFAULT_FLAGS]
    try:
        flags = shlex.split(text)
    except ValueError as error:
        raise ConfigError(FLAGS_ENV, f"{text!r} does not split into flags ({str(error).lower()})") from None
    for flag in flags:
        if not ALLOWED_FLAGS.fullmatch(flag):
            raise ConfigError(FLAGS_ENV, f"{flag!r} is not allowed; allowed: {ALLOWED_FLAGS_TEXT}")
    return flags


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


def compile_functions(name: str, key: str, names: list[str], build: Callable[[], list[ca.Function]],
                      about: dict | None = None, in_background: bool = False) -> tuple[dict[str, ca.Function] | None, CompiledLibrary]:
    """The functions ``names`` from the cached library of ``key``, built by ``build`` and compiled first on a
    miss. ``key`` must determine the generated code (e.g. the serialized functions it is derived from); it is
    hashed with this module's source (how code is generated and compiled), the compiler, its target, its flags
    and CasADi's version into the library's name. ``about`` (JSON-able: what the library is for) goes into its
    record, with the key's full digest. A compile of the same library under way in a live process on this host
    is waited for rather than repeated. A library is loaded only once verified against its record
    (:func:`verify_library`): one without a record, or that does not match it (a foreign file at its name, one
    truncated by a crash, another key's library copied there), or that does not load, is compiled again (once),
    with a warning that names it and says why.

    ``in_background``: on a miss (or a broken library), nothing is loaded (``None``): the code is generated
    here and compiled by a detached process (:func:`start_background_compile`), unless one is under way
    already; the record's ``background`` says which. Raises :class:`CompileError` when there is no C compiler
    or it fails."""
    command = compiler()
    if command is None:
        raise CompileError(NO_COMPILER)
    started = time.perf_counter()
    flags = compiler_flags()
    library, digest = library_location(name, key)
    about = {**(about or {}), "name": name, "functions": list(names), "flags": flags, "key_sha256": digest}
    hash_time_s = time.perf_counter() - started

    def in_the_background() -> tuple[None, CompiledLibrary]:
        owner = compile_under_way(library)
        failed = None if owner else recent_failure(library)
        if owner:
            background = f"under way in process {owner}"
        elif failed is not None:
            background = f"not started: it failed {duration_text(time.time() - failed[1])} ago ({failed[0]}); `fittsctl cache clear` lets it try again"
        else:
            background = start_background_compile([*command, *flags], _generated_code(name, names, build), library, about)
        return None, CompiledLibrary(library.name, False, hash_time_s, 0.0, 0.0, background)

    compile_time_s, compiled = 0.0, False
    if not os.path.lexists(library):
        if in_background:
            return in_the_background()
        owner = compile_under_way(library)
        started = time.perf_counter()
        if owner:
            _wait_for_compile(owner, library, name)
        if not os.path.lexists(library):
            _compile_with_notices(name, [*command, *flags], names, build, library, about, replace=False)
            compiled = True
        compile_time_s = time.perf_counter() - started
    for attempt in range(2):
        if attempt:
            compile_under_way(library)  # compile folders of this library left by a crash go
            started = time.perf_counter()
            _compile_with_notices(name, [*command, *flags], names, build, library, about, replace=True)
            compile_time_s, compiled = compile_time_s + time.perf_counter() - started, True
        started = time.perf_counter()
        try:
            verify_library(library, digest)
            loaded = {function_name: ca.external(function_name, str(library)) for function_name in names}
            break
        except (RuntimeError, CompileError) as error:
            lines = str(error).strip().splitlines()
            said = str(error) if isinstance(error, UnverifiedLibrary) else f"{library.name}: {lines[-1] if lines else 'no reason given'}"
            if attempt:
                raise CompileError(f"cannot load the compiled {said}") from None
            logger.warning(f"fittsctl: not loading the cached {said}; compiling it again"
                           f"{' in the background' if in_background else ''}")
            if in_background:  # compiled again in the background too (a process that loaded it keeps its copy)
                for path in (library, library_record_path(library)):
                    _remove(path)
                return in_the_background()
    record = CompiledLibrary(library.name, compiled, hash_time_s, compile_time_s, time.perf_counter() - started)
    return loaded, record


def library_location(name: str, key: str) -> tuple[Path, str]:
    """Where the library of ``name`` and ``key`` is cached under the current compiler and flags, and the full
    digest it is named by (:func:`compile_functions`)."""
    command, flags = compiler() or [], compiler_flags()
    identity = (key, Path(__file__).read_text(), _compiler_identity(tuple(command)), *flags, ca.__version__)
    digest = hashlib.sha256("\n".join(identity).encode()).hexdigest()
    return cache_folder() / f"{name}-{digest[:24]}{LIBRARY_SUFFIX}", digest


def compile_for_setting(setting: str, name: str, key: str, names: list[str], build: Callable[[], list[ca.Function]],
                        expected_solves: float = float("inf"), break_even_solves: float = 0.0,
                        about: dict | None = None) -> tuple[dict[str, ca.Function] | None, CompiledLibrary | None, str]:
    """:func:`compile_functions` under a ``solver.compile`` setting and the solves the run expects
    (:func:`compile_choice`; by default it compiles first): ``(functions, library, "")``, or ``(None, library,
    why)`` for the virtual machine: ``never`` (library None); a one-off run while the library compiles in the
    background (``library.background`` says how); ``auto`` without a C compiler or when it fails (said once
    per process; library None); ``always`` raises :class:`ConfigError` instead. A bad ``$FITTSCTL_CFLAGS`` is
    :class:`ConfigError` under ``auto`` and ``always`` alike (:func:`compiler_flags`)."""
    choice = compile_choice(setting, expected_solves, break_even_solves)
    if choice == NOT_COMPILED:
        return None, None, "solver.compile never"
    try:
        loaded, library = compile_functions(name, key, names, build, about, in_background=choice == IN_BACKGROUND)
    except CompileError as error:
        return None, None, _without_compilation(setting, error)
    if loaded is None:
        solves = f"{expected_solves:g} solve{'s' if expected_solves != 1 else ''} expected"
        if library.background.startswith("not started"):
            note_once(f"fittsctl: the background compile of {name}'s derivatives was {library.background}; "
                      "the NLP runs in CasADi's virtual machine (slower, same results)")
            return None, library, f"one-off run ({solves}); the background compile was {library.background}"
        logger.info(f"solving on CasADi's virtual machine while {name}'s derivatives compile to C in the background "
                    f"({library.background}) for later runs, cached in {cache_folder()}")
        return None, library, f"one-off run ({solves}, compiling first repays from {break_even_solves:g}); " \
                              f"compiling in the background for later runs ({library.background})"
    return loaded, library, ""


def compiler_missing(setting: str) -> str | None:
    """``None`` when a C compiler is found; else why the virtual machine runs (``auto``, said once per process),
    or :class:`ConfigError` (``always``). ``$FITTSCTL_CFLAGS`` is checked first (:func:`compiler_flags`), before
    anything is built: a bad value is :class:`ConfigError` under ``auto`` too."""
    compiler_flags()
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


def _compile_with_notices(name: str, command: list[str], names: list[str], build: Callable[[], list[ca.Function]],
                          library: Path, about: dict, replace: bool) -> None:
    """Generate and compile the library in the foreground, saying so at the start and every
    :data:`NOTICE_EVERY_S` seconds after (logger ``fittsctl``, as INFO)."""
    folder = library.parent
    started = time.monotonic()
    logger.info(f"compiling {name}'s derivatives to C (once; cached in {folder})")

    def notice() -> None:
        logger.info(f"compiling {name}'s derivatives to C: {duration_text(time.monotonic() - started)} elapsed "
                    f"(once; cached in {folder})")

    _compile(command, _generated_code(name, names, build), library, replace, about, notice)


def _compile(command: list[str], code: str, library: Path, replace: bool = False, about: dict | None = None,
             notice: Callable[[], None] | None = None) -> None:
    """Compile ``code`` into ``library`` in a temporary folder beside it (its owner recorded), then publish it
    (:func:`_publish`). ``replace``: the library there is broken, replace it. ``notice`` is called every
    :data:`NOTICE_EVERY_S` seconds while the compiler runs."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=f"{COMPILING_PREFIX}{library.stem}-") as scratch:
            _write_owner(Path(scratch), os.getpid(), time.time() + STALE_COMPILE_S)
            (Path(scratch) / "code.c").write_text(code)
            _build_and_publish(command, Path(scratch), library, replace, about or {}, notice)
    except OSError as error:
        raise _write_error(library.parent, error) from None


def _write_error(folder: Path, error: OSError) -> CompileError:
    """A failure to write the cache folder, as one line: a full disk or quota says so plainly."""
    if error.errno in SPACE_ERRNOS:
        return CompileError(_no_space(folder, " (disk quota exceeded)" if error.errno == errno.EDQUOT else ""))
    return CompileError(f"cannot write the compile cache {folder}: {error.strerror or error}")


def _no_space(folder: Path, detail: str = "") -> str:
    return f"no space left in the cache folder {folder}{detail}"


def _build_and_publish(command: list[str], scratch: Path, library: Path, replace: bool, about: dict,
                       notice: Callable[[], None] | None = None, timeout_s: float | None = None) -> None:
    """Run the compiler on ``scratch/code.c`` and publish the result as ``library`` (:func:`_publish`). A full
    disk or quota, said by the compiler (its linker) or met when publishing, is said as such."""
    source, built = scratch / "code.c", scratch / library.name
    returncode, errors = _run_compiler([*command, "-shared", "-fPIC", str(source), "-o", str(built)], scratch, notice, timeout_s)
    if returncode != 0:
        for text, detail in SPACE_MESSAGES.items():
            if text in errors:
                raise CompileError(_no_space(library.parent, detail))
        lines = [line for line in errors.splitlines() if "error" in line] or errors.strip().splitlines()
        raise CompileError(f"{Path(command[0]).name} failed on the generated code: {lines[0] if lines else returncode}")
    try:
        _publish(built, library, replace, {**about, "command": command}, scratch)
    except OSError as error:
        raise _write_error(library.parent, error) from None


_PR_SET_PDEATHSIG = 1
_GROUP_DIES_TOGETHER = 'trap "kill -9 0" TERM; "$@" & wait $!'
"""Run by ``sh`` around the compiler: on SIGTERM (its parent-death signal) kill the whole process group, i.e.
the compiler and its own children (``cc1``, ``as``, ``ld``), which outlive a killed ``gcc`` otherwise."""


@cache
def _prctl() -> Callable | None:
    """libc's ``prctl`` (Linux), loaded before any fork; None elsewhere."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def _die_with_parent(parent_pid: int, death_signal: int) -> Callable[[], None]:
    """A ``preexec_fn``: the child leads a process group of its own and gets ``death_signal`` when this process
    dies (Linux; elsewhere only the group, which this process kills when it ends the compile)."""
    prctl = _prctl()

    def run() -> None:
        os.setpgid(0, 0)
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, death_signal)
            if os.getppid() != parent_pid:  # this process died before the signal was armed
                os._exit(1)

    return run


def _run_compiler(argv: list[str], scratch: Path, notice: Callable[[], None] | None,
                  timeout_s: float | None) -> tuple[int, str]:
    """The compiler's return code and stderr; ``notice()`` every :data:`NOTICE_EVERY_S` seconds while it runs.
    The compiler runs in a process group of its own, with its temporary files in ``scratch`` (``$TMPDIR``), and
    the whole group is killed if this raises (Ctrl-C, a signal), runs past ``timeout_s``, or this process is
    killed outright (SIGKILL, the OOM killer: :data:`_GROUP_DIES_TOGETHER` under the parent-death signal)."""
    deadline = time.monotonic() + timeout_s if timeout_s is not None else None
    if shutil.which(argv[0]) is None:
        raise CompileError(f"cannot run the C compiler {argv[0]}: not an executable file")
    shell = shutil.which("sh")
    wrapped, death_signal = ([shell, "-c", _GROUP_DIES_TOGETHER, "sh", *argv], signal.SIGTERM) if shell else (argv, signal.SIGKILL)
    try:
        process = subprocess.Popen(wrapped, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, errors="replace", env={**os.environ, "TMPDIR": str(scratch)},
                                   preexec_fn=_die_with_parent(os.getpid(), int(death_signal)))
    except OSError as error:
        raise CompileError(f"cannot run the C compiler {argv[0]}: {error.strerror or error}") from None
    try:
        while True:
            wait = NOTICE_EVERY_S if deadline is None else max(0.0, min(NOTICE_EVERY_S, deadline - time.monotonic()))
            try:
                _, errors = process.communicate(timeout=wait)
                return process.returncode, errors
            except subprocess.TimeoutExpired:
                if deadline is not None and time.monotonic() >= deadline:
                    raise CompileError(f"{Path(argv[0]).name} did not finish in {duration_text(timeout_s)}") from None
                if notice is not None:
                    notice()
    except BaseException:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except OSError:
            process.kill()
        process.wait()
        raise


def _publish(built: Path, library: Path, replace: bool, about: dict, scratch: Path) -> None:
    """Publish ``built`` as ``library`` by a hard link, which never replaces a library that another process
    (another node, over NFS) may have loaded, then write its record atomically (a temporary file in ``scratch``,
    renamed) with the sha256 and size of ``built``, hashed before it is linked. A file at ``library`` already
    (another process published the same key first) is kept if it verifies against its own record
    (:func:`verify_library`), else replaced, with a warning; ``replace``: the library there is broken, replace
    it. Without its record a library is never loaded, so if the record cannot be written ours is removed."""
    with open(built, "rb") as handle:
        os.fsync(handle.fileno())
        status = os.fstat(handle.fileno())
        sha256 = _sha256(handle)
    if not replace:
        try:
            os.link(built, library)
        except FileExistsError:
            why = _unverified(library, about.get("key_sha256"), scratch)
            if why is None:
                return
            logger.warning(f"fittsctl: replacing the cached {library.name}: {why}")
            replace = True
        except OSError:  # a file system without hard links
            replace = True
    if replace:
        os.replace(built, library)
    record = {
        **about,
        "library": library.name,
        "sha256": sha256,
        "bytes": status.st_size,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "casadi": ca.__version__,
        "fittsctl": _version(),
    }
    written = scratch / "record.json"
    try:
        written.write_text(json.dumps(record, indent=1))
        with open(written, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(written, library_record_path(library))
    except OSError:
        try:
            if os.path.samestat(os.lstat(library), status):
                os.unlink(library)
        except OSError:
            pass
        raise
    library.with_suffix(FAILED_SUFFIX).unlink(missing_ok=True)


def library_record_path(library: Path) -> Path:
    """The record beside ``library``: ``<name>-<hash>.json``."""
    return library.with_suffix(RECORD_SUFFIX)


def _read_regular(path: Path) -> bytes | None:
    """The bytes of ``path`` if it is a regular file (a symbolic link is not followed, a FIFO or device not
    opened for reading) of at most :data:`RECORD_LIMIT_BYTES`; else None."""
    try:
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    with os.fdopen(descriptor, "rb") as handle:
        status = os.fstat(descriptor)
        if not stat.S_ISREG(status.st_mode) or status.st_size > RECORD_LIMIT_BYTES:
            return None
        try:
            return handle.read(RECORD_LIMIT_BYTES + 1)
        except OSError:
            return None


def _read_json(path: Path) -> dict | None:
    """The JSON object in the regular file ``path`` (:func:`_read_regular`), or None."""
    data = _read_regular(path)
    try:
        document = json.loads(data) if data is not None else None
    except ValueError:
        return None
    return document if isinstance(document, dict) else None


def library_record(library: Path) -> dict | None:
    """What ``library``'s record says (:func:`_publish`), or None: no record, one that is not a regular file or
    cannot be read, or one that names another library."""
    record = _read_json(library_record_path(library))
    return record if record is not None and record.get("library") == library.name else None


def verify_library(library: Path, key_sha256: str | None = None) -> None:
    """Raise :class:`UnverifiedLibrary` unless ``library`` is the library fittsctl compiled there: a regular file
    (not a symbolic link, not a device) whose record names it, was written for ``key_sha256`` (the key's full
    digest, when given), and holds its size and sha256. A library without a record is not verified. Hashing
    costs 0.7 ms per MB (2 ms for the feedback plan's); a record not there yet while a compile of the library
    is under way is waited for (:data:`RECORD_WAIT_S`)."""
    why = _unverified(library, key_sha256)
    if why is not None:
        raise UnverifiedLibrary(f"{library.name}: {why}")


def _unverified(library: Path, key_sha256: str | None, own_scratch: Path | None = None) -> str | None:
    """Why ``library`` is not verified (:func:`verify_library`), or None. ``own_scratch``: the caller's own
    compile folder, which is no sign of another publisher at work."""
    try:
        status = os.lstat(library)
    except OSError as error:
        return f"cannot be read ({error.strerror or error})"
    if stat.S_ISLNK(status.st_mode):
        return "a symbolic link, not a library fittsctl compiled"
    if not stat.S_ISREG(status.st_mode):
        return "not a regular file"
    record_path = library_record_path(library)
    raw = _read_json(record_path)
    waited_until = time.monotonic() + RECORD_WAIT_S
    while raw is None and time.monotonic() < waited_until and _publisher_at_work(library, own_scratch):
        time.sleep(RECORD_POLL_S)
        raw = _read_json(record_path)
    if raw is None:
        return "no record of it beside it (fittsctl did not compile it, or its record is gone)"
    if raw.get("library") != library.name:
        return f"its record names another library ({raw.get('library')!r})"
    if key_sha256 is not None and raw.get("key_sha256") != key_sha256:
        return "its record was written for another key"
    if raw.get("bytes") != status.st_size:
        return f"{status.st_size} bytes where its record says {raw.get('bytes')} (truncated, or another file)"
    try:
        descriptor = os.open(library, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError as error:
        return f"cannot be read ({error.strerror or error})"
    with os.fdopen(descriptor, "rb") as handle:
        if not os.path.samestat(os.fstat(descriptor), status):
            return "replaced while it was checked"
        sha256 = _sha256(handle)
    if sha256 != raw.get("sha256"):
        return "does not match the sha256 recorded when it was compiled"
    return None


def _sha256(handle) -> str:
    """The sha256 of what remains of the open binary file ``handle`` (``hashlib.file_digest`` is Python 3.11's)."""
    digest = hashlib.sha256()
    for block in iter(lambda: handle.read(1 << 20), b""):
        digest.update(block)
    return digest.hexdigest()


def _publisher_at_work(library: Path, own_scratch: Path | None) -> bool:
    """Whether a compile folder of ``library`` other than ``own_scratch`` exists: its publisher may be between
    linking the library and writing its record."""
    own = own_scratch.name if own_scratch is not None else None
    return any(scratch.name != own for scratch in library.parent.glob(f"{COMPILING_PREFIX}{library.stem}-*"))


def _remove(path: Path) -> None:
    """Remove the file (or symbolic link) ``path`` if it can be; publishing replaces it otherwise."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def _version() -> str:
    from fittsctl import __version__

    return __version__


def duration_text(seconds: float) -> str:
    """``1h02m``, ``3m05s`` or ``12s``."""
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{seconds:02d}s" if minutes else f"{seconds}s"


# --- compiles under way: their owners, the stale ones, waiting for one, and the background compile ----------


def _write_owner(scratch: Path, pid: int, deadline: float) -> None:
    """Record the compile folder's owner: this host, process ``pid``, when it started (:func:`_process_start`:
    a later process given the same id is not the owner), and the time (epoch s) after which the folder is stale
    whatever the process."""
    written = scratch / f"{OWNER_FILE}.{pid}"
    owner = {"host": socket.gethostname(), "pid": pid, "started": _process_start(pid), "deadline": deadline}
    written.write_text(json.dumps(owner))
    os.replace(written, scratch / OWNER_FILE)


def _owner(scratch: Path) -> dict | None:
    try:
        owner = json.loads((scratch / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return None
    return owner if isinstance(owner, dict) and {"host", "pid", "deadline"} <= owner.keys() else None


def _process_start(pid: int) -> str | None:
    """When process ``pid`` started, in clock ticks since boot (Linux, ``/proc``), or None where unknown."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, ended but not reaped by its parent yet, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    except OSError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc (not Linux): it exists


def _live_owner(scratch: Path) -> int | None:
    """The process compiling in ``scratch`` if it runs on this host and is alive, 0 if the folder is not stale
    but its owner cannot be checked (another host, an older fittsctl, a folder just made), None if stale."""
    owner = _owner(scratch)
    if owner is not None and owner["host"] == socket.gethostname():
        pid, started = int(owner["pid"]), owner.get("started")
        same = started is None or _process_start(pid) in (None, started)  # not a later process with its id
        return pid if time.time() < float(owner["deadline"]) and _alive(pid) and same else None
    try:
        young = time.time() - scratch.stat().st_mtime <= STALE_COMPILE_S
    except OSError:
        return None
    return 0 if young else None


def compile_under_way(library: Path) -> int | None:
    """The live process on this host compiling ``library``, if any; stale compile folders of ``library``
    (their owner gone: a crash, a kill, a background compile past its limit) are removed on the way."""
    found = None
    for scratch in library.parent.glob(f"{COMPILING_PREFIX}{library.stem}-*") if library.parent.is_dir() else ():
        owner = _live_owner(scratch)
        if owner is None:
            shutil.rmtree(scratch, ignore_errors=True)
        elif owner and found is None:
            found = owner
    return found


def _wait_for_compile(owner: int, library: Path, name: str) -> None:
    """Wait while a live process on this host compiles ``library``, saying so every :data:`NOTICE_EVERY_S`
    seconds; return when the library is there or no live compile of it remains (then the caller compiles)."""
    folder = library.parent
    started = time.monotonic()
    next_notice = started + NOTICE_EVERY_S
    logger.info(f"waiting for the compile of {name}'s derivatives under way in process {owner} (once; cached in {folder})")
    while not os.path.lexists(library) and compile_under_way(library) is not None:
        time.sleep(WAIT_POLL_S)
        if time.monotonic() >= next_notice:
            next_notice += NOTICE_EVERY_S
            logger.info(f"waiting for the compile of {name}'s derivatives under way in process {owner}: "
                        f"{duration_text(time.monotonic() - started)} elapsed (once; cached in {folder})")


def start_background_compile(command: list[str], code: str, library: Path, about: dict) -> str:
    """Compile ``code`` into ``library`` in a detached process (its own session: Ctrl-C and a closed terminal
    leave it running; lower priority) that publishes as a foreground compile does and ends itself, and its
    compiler, after :data:`BACKGROUND_LIMIT_S`. The code and the command go into a compile folder in the
    cache folder, owned by the new process. Returns ``started in process N`` or ``not started: why``."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(dir=library.parent, prefix=f"{COMPILING_PREFIX}{library.stem}-"))
    except OSError as error:
        return f"not started: {_write_error(library.parent, error)}"
    deadline = time.time() + BACKGROUND_LIMIT_S
    try:
        (scratch / "code.c").write_text(code)
        (scratch / SPEC_FILE).write_text(json.dumps({"command": command, "library": str(library), "about": about,
                                                     "deadline": deadline}))
        package_root = str(Path(__file__).resolve().parents[2])
        environment = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        process = subprocess.Popen(
            [sys.executable, "-m", "fittsctl.ocp.compilation", str(scratch)], stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True, env=environment,
        )
    except OSError as error:
        shutil.rmtree(scratch, ignore_errors=True)
        why = _write_error(library.parent, error) if error.errno in SPACE_ERRNOS else error.strerror or error
        return f"not started: {why}"
    _background.append(process)
    try:  # until this is written the folder's owner is unknown: neither waited for nor removed for an hour
        _write_owner(scratch, process.pid, deadline)
    except OSError:
        pass  # the process removed the folder already (it failed at once)
    return f"started in process {process.pid}"


_background: list[subprocess.Popen] = []
"""Background compiles started by this process (kept so that they are not reaped as garbage)."""


def _compile_in_background(scratch: Path) -> int:
    """The background compile's process (its starter records it as the owner of ``scratch``): compile and
    publish, then remove ``scratch``; a signal (SIGTERM, SIGHUP, SIGINT) or the limit (SIGALRM) ends it the same way,
    its compiler killed. Exit code 0 when the library was published."""

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGALRM):
        signal.signal(signum, stop)
    try:
        spec = json.loads((scratch / SPEC_FILE).read_text())
        try:
            os.nice(BACKGROUND_NICE)
        except OSError:
            pass
        remaining = float(spec["deadline"]) - time.time()
        if remaining <= 0:
            return 1
        signal.alarm(max(1, int(remaining) + 1))
        _build_and_publish(list(spec["command"]), scratch, Path(spec["library"]), False, dict(spec["about"]),
                           timeout_s=remaining)
        return 0
    except (CompileError, OSError, ValueError, KeyError, TypeError) as error:
        try:  # a failure note, so that later one-off runs say why instead of starting the same compile again
            failed = Path(spec["library"]).with_suffix(FAILED_SUFFIX)
            written = scratch / "failed.json"
            written.write_text(json.dumps({"error": " ".join(str(error).split()) or type(error).__name__, "time": time.time()}))
            os.replace(written, failed)
        except (OSError, NameError, KeyError, TypeError, ValueError):
            pass
        return 1
    finally:
        signal.alarm(0)
        shutil.rmtree(scratch, ignore_errors=True)


def recent_failure(library: Path) -> tuple[str, float] | None:
    """``(why, when)`` of a background compile of ``library`` that failed less than :data:`FAILED_RETRY_S`
    ago (:func:`_compile_in_background` notes it beside the library), else None."""
    note = _failure_note(library.with_suffix(FAILED_SUFFIX))
    if note is None:
        return None
    when = float(note["time"])
    return (str(note.get("error", "")), when) if time.time() - when < FAILED_RETRY_S else None


def _failure_note(path: Path) -> dict | None:
    """The failure note at ``path`` if it is one in fittsctl's format (``error``, ``time``), else None."""
    note = _read_json(path) or {}
    try:
        float(note["time"])
    except (KeyError, TypeError, ValueError):
        return None
    return note if isinstance(note.get("error"), str) else None


@dataclass(frozen=True)
class CacheContents:
    """What the cache folder holds."""

    folder: Path
    libraries: tuple[Path, ...]
    """The regular files named as fittsctl names its libraries (symbolic links are not followed)."""

    @property
    def size_bytes(self) -> int:
        return sum(_size(library) for library in self.libraries)


def _size(path: Path) -> int:
    try:
        return os.lstat(path).st_size
    except OSError:
        return 0


def cache_contents() -> CacheContents:
    """The libraries in the cache folder (none if it does not exist)."""
    folder = cache_folder()
    libraries = tuple(sorted(
        Path(entry.path) for entry in os.scandir(folder)
        if entry.name.endswith(LIBRARY_SUFFIX) and OWN_FILE.match(entry.name) and entry.is_file(follow_symlinks=False)
    )) if folder.is_dir() else ()
    return CacheContents(folder, libraries)


UNKNOWN_LIBRARY = "unknown (no record of it: never loaded, and left by cache clear)"
"""What ``fittsctl cache info`` says of a library without a record naming it."""


def library_info(library: Path) -> dict:
    """One library as ``fittsctl cache info`` shows it: ``name``, ``bytes`` and, from its record, what it is
    for (``formulation``, ``intervals`` N, ``model``: the model's kind, whose every parameter value the library
    serves (a library of an earlier version also has ``model_sha256``, 12 hex digits of the parameters it was built
    for), ``hessian``, ``flags``, ``created`` (UTC), ``sha256``), and ``about``: those in one line, or
    :data:`UNKNOWN_LIBRARY` for a library without a record."""
    info = {"name": library.name, "bytes": _size(library)}
    record = library_record(library)
    if record is None:
        return {**info, "about": UNKNOWN_LIBRARY}
    keys = ("formulation", "formulation_detail", "intervals", "model", "model_sha256", "hessian", "flags", "created", "sha256")
    info.update({key: record.get(key) for key in keys})
    parts = []
    if record.get("formulation"):
        detail = record.get("formulation_detail")
        parts.append(f"{record['formulation']}" + (f" ({detail})" if detail else ""))
    if record.get("intervals") is not None:
        parts.append(f"N = {record['intervals']}")
    if record.get("model_sha256"):
        parts.append(f"model {record['model_sha256']}" + (f" ({record['model']})" if record.get("model") else ""))
    elif record.get("model"):
        parts.append(f"model {record['model']}")
    if record.get("hessian"):
        parts.append(f"{record['hessian']} Hessian")
    if record.get("flags"):
        parts.append(" ".join(record["flags"]))
    if record.get("created"):
        created = str(record["created"])
        parts.append(f"created {created[:16].replace('T', ' ')} UTC" if created.endswith("+00:00") else f"created {created}")
    return {**info, "about": ", ".join(parts) or UNKNOWN_LIBRARY}


@dataclass(frozen=True)
class ClearedCache:
    """What ``fittsctl cache clear`` did."""

    folder: Path
    removed: int
    """How many libraries were removed."""
    left: tuple[str, ...]
    """The names of the entries left in the folder that fittsctl did not write (compiles under way aside)."""


def clear_cache() -> ClearedCache:
    """Remove what fittsctl wrote into the cache folder and nothing else: each library it recorded as its own (a
    regular file named as :data:`OWN_FILE`, whose record beside it, a regular file too, names it), records and
    failure notes in fittsctl's format, and compile folders left by a crash (whose owner on this host is gone,
    or older than :data:`STALE_COMPILE_S` when the owner cannot be checked; a live one is a compile under way).
    A symbolic link is never followed; a library without a record, and any other entry, stays and is listed in
    ``left``. A process that has loaded a library keeps it; on NFS, clear a shared cache only when no sweep is
    running. The folder may be a symbolic link to one."""
    folder = cache_folder()
    if not folder.is_dir():
        return ClearedCache(folder, 0, ())
    entries = sorted(os.scandir(folder), key=lambda entry: entry.name)
    removed, left = 0, []
    for entry in entries:  # the libraries first: a record names its library until that is gone
        if entry.name.endswith(LIBRARY_SUFFIX) and OWN_FILE.match(entry.name) and entry.is_file(follow_symlinks=False) \
                and library_record(Path(entry.path)) is not None and _unlinked(entry.path):
            removed += 1
    for entry in entries:
        path = Path(entry.path)
        if entry.name.startswith(COMPILING_PREFIX) and entry.is_dir(follow_symlinks=False):
            if _live_owner(path) is None:
                shutil.rmtree(path, ignore_errors=True)
        elif not os.path.lexists(path):
            continue  # a library removed above, or something another process removed
        elif OWN_FILE.match(entry.name) and entry.is_file(follow_symlinks=False) and _own_note(path) and _unlinked(path):
            continue
        else:
            left.append(entry.name)
    return ClearedCache(folder, removed, tuple(left))


def _own_note(path: Path) -> bool:
    """Whether ``path`` is a record (it names the library of its name) or a failure note in fittsctl's format."""
    if path.suffix == RECORD_SUFFIX:
        return library_record(path.with_suffix(LIBRARY_SUFFIX)) is not None
    return path.suffix == FAILED_SUFFIX and _failure_note(path) is not None


def _unlinked(path: str | Path) -> bool:
    """Remove ``path``; False if it was gone already."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        return False
    return True


def note_once(message: str) -> None:
    """Log ``message`` as a warning the first time it is seen in this process."""
    if message not in _noted:
        _noted.add(message)
        logger.warning(message)


_noted: set[str] = set()


if __name__ == "__main__":  # the background compile: python -m fittsctl.ocp.compilation FOLDER
    if len(sys.argv) != 2:
        sys.exit("usage: python -m fittsctl.ocp.compilation COMPILE_FOLDER (started by fittsctl itself)")
    sys.exit(_compile_in_background(Path(sys.argv[1])))

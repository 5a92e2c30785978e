"""C code generation for CasADi functions, compiled once and cached on disk.

A generated source is compiled with the system C compiler into a shared
library named by the SHA-256 of the source (and the compiler command), in a
per-user cache directory (``$FLIPNLP_CACHE_DIR``, else
``$XDG_CACHE_HOME/flipnlp``, else ``~/.cache/flipnlp``). A second process with
the same structure generates the same source and loads the library instead of
compiling. Concurrent builders of one key each compile under a temporary name
and rename into place, and every library is loaded only after its checksum
(written beside it) matches: a truncated or corrupt file is rebuilt, never
loaded. Without a compiler, or with ``compile=False``, callers fall back to
CasADi's virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca

OPTIMISATION = "-O1"  # -O2 compiles the NLP's Hessian 2-3x slower for a few per cent of run time
ENV_CACHE_DIR = "FLIPNLP_CACHE_DIR"
COMPILED, VM = "compiled C", "CasADi VM"


class CompileError(RuntimeError):
    """The C compiler failed on generated code (its message is kept)."""


@dataclass
class BuildInfo:
    """How a solver's functions are evaluated, and what building them cost [s].

    ``evaluation`` is ``"compiled C"``, ``"CasADi VM"`` or ``"torch"``; ``cache``
    is ``"hit"`` or ``"miss"`` for compiled C (``"off"`` otherwise);
    ``build_time_s`` includes ``compile_time_s``.
    """

    evaluation: str
    cache: str = "off"
    build_time_s: float = 0.0
    compile_time_s: float = 0.0
    library: str | None = None
    notice: str | None = None

    @property
    def compiled(self) -> bool:
        return self.evaluation == COMPILED

    def to_dict(self) -> dict:
        return asdict(self)


def default_cache_dir() -> Path:
    """``$FLIPNLP_CACHE_DIR``, else ``$XDG_CACHE_HOME/flipnlp``, else ``~/.cache/flipnlp``."""
    if os.environ.get(ENV_CACHE_DIR):
        return Path(os.environ[ENV_CACHE_DIR])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "flipnlp"


def compiler_command() -> list[str] | None:
    """The C compiler (``$CC``, else ``cc``, else ``gcc``) as a command, or ``None`` when there is none."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc"]
    for candidate in candidates:
        words = shlex.split(candidate)
        if words and shutil.which(words[0]):
            return words
    return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def compile_source(source: str, name: str, cache_dir: Path | None = None) -> tuple[Path, bool, float]:
    """Compile C ``source`` into a cached shared library.

    Returns
    -------
    library : path of the ``.so``.
    hit : True when a valid library was already cached.
    seconds : compile time (0 on a hit).

    Raises
    ------
    CompileError
        No compiler, or the compiler failed.
    """
    compiler = compiler_command()
    if compiler is None:
        raise CompileError("no C compiler on PATH (set CC)")
    command = [*compiler, OPTIMISATION, "-fPIC", "-shared"]
    key = hashlib.sha256((" ".join(command) + "\n" + ca.__version__ + "\n" + source).encode()).hexdigest()[:20]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    library, checksum = cache / f"{name}-{key}.so", cache / f"{name}-{key}.sha256"
    if library.is_file() and checksum.is_file() and checksum.read_text().strip() == _sha256(library):
        return library, True, 0.0
    c_file = cache / f"{name}-{key}.c"  # one fixed name: every builder's library has the same bytes
    _write_atomic(c_file, source.encode())
    fd, tmp = tempfile.mkstemp(dir=cache, prefix=f".{name}-{key}.", suffix=".so")
    os.close(fd)
    t0 = time.perf_counter()
    try:
        done = subprocess.run([*command, str(c_file), "-o", tmp], capture_output=True, text=True)
        if done.returncode != 0:
            first = (done.stderr.strip().splitlines() or ["no message"])[0]
            raise CompileError(f"{compiler[0]} failed on {c_file.name}: {first}")
        digest = _sha256(Path(tmp))
        os.replace(tmp, library)
    finally:
        Path(tmp).unlink(missing_ok=True)
    _write_atomic(checksum, digest.encode())
    return library, False, time.perf_counter() - t0


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def generate(functions: list[ca.Function]) -> str:
    """C source of ``functions`` (one translation unit, CasADi's code generator)."""
    generator = ca.CodeGenerator("generated.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(tmp + os.sep)
        return (Path(tmp) / "generated.c").read_text()


def compiled_function(function: ca.Function, cache_dir: Path | None = None) -> tuple[ca.Function, BuildInfo]:
    """``function`` evaluated from generated, compiled C (same inputs and outputs).

    Falls back to ``function`` itself (CasADi's virtual machine) when no compiler
    is available; :attr:`BuildInfo.notice` then says so.
    """
    t0 = time.perf_counter()
    name = function.name()
    try:
        library, hit, seconds = compile_source(generate([function]), name, cache_dir)
    except CompileError as exc:
        return function, BuildInfo(VM, build_time_s=time.perf_counter() - t0, notice=f"{exc}; using CasADi's VM")
    compiled = ca.external(name, str(library))
    return compiled, BuildInfo(COMPILED, "hit" if hit else "miss", time.perf_counter() - t0, seconds, str(library))

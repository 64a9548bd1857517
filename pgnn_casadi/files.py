"""Files of the user: reading their text files, writing outputs without ever losing earlier ones.

What every stage uses:

* :func:`read_user_text`: UTF-8 text with an optional byte-order mark, or an error naming the byte;
* :func:`atomic_write_text`: one file, complete or not at all;
* :class:`OutputDir` / :func:`output_dir`: the one way a command writes a directory. The result is
  built in a hidden sibling of ``--out``; the exists/``--force`` decision is taken under a lock held
  until publication, so of two runs into one ``--out`` one proceeds and the other stops with
  :class:`~pgnn_casadi.errors.OutputBusyError` naming the first; publication swaps the new directory
  in with one atomic exchange (``renameat2(RENAME_EXCHANGE)`` on Linux), so at every instant ``--out``
  is the complete old result or the complete new one. A symlinked ``--out`` is followed (the result
  lands in its target). Leftovers of a killed run are removed by the next run into the same ``--out``.
  Permissions follow the umask (0755 / 0644 by default);
* :func:`check_output_dir`: refusing an output directory whose replacement would destroy inputs;
* :func:`private_temp_dir`: a per-process directory outside the working directory (CasADi's JIT
  temporaries go there);
* :data:`MINMAX_PRELUDE` / :func:`prelude_header`: the C prelude of every Function the toolkit
  compiles (``fmax``/``fmin`` inline, see :data:`MINMAX_PRELUDE`).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import datetime
import errno
import fcntl
import hashlib
import os
import shlex
import shutil
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType

from .errors import ConfigurationError, InputFileError, OutputBusyError, OutputExistsError

__all__ = [
    "MINMAX_PRELUDE",
    "SAME_NUMBERS_CFLAGS",
    "OutputDir",
    "atomic_write_text",
    "check_output_dir",
    "file_mode",
    "output_dir",
    "prelude_header",
    "private_temp_dir",
    "read_user_text",
]


def read_user_text(path: Path, what: str, error: type[InputFileError] = InputFileError) -> str:
    """The text of a UTF-8 file, with a leading byte-order mark removed.

    Spreadsheet programs write "CSV UTF-8" with a BOM, which would otherwise become part of the
    first column name. A file in another encoding raises ``error`` naming the file, the offending
    byte and the fix.

    Examples
    --------
    >>> import tempfile, os
    >>> p = Path(tempfile.mkdtemp()) / "t.csv"
    >>> _ = p.write_bytes(b"\\xef\\xbb\\xbfu_pct,dp_bar\\n")
    >>> read_user_text(p, "valve table")
    'u_pct,dp_bar\\n'
    >>> _ = p.write_bytes("# 50 \\u00b0C\\n".encode("latin-1"))
    >>> try:
    ...     read_user_text(p, "valve table")
    ... except InputFileError as exc:
    ...     print(str(exc).split(": ", 1)[1][:40])
    not UTF-8 text (byte 0xb0 at offset 5);
    """
    data = path.read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(
            f"{what} {path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save it "
            f'as UTF-8 (e.g. "CSV UTF-8" in a spreadsheet) or remove the non-ASCII characters'
        ) from None


def atomic_write_text(path: str | os.PathLike[str], text: str, *, force: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically; refuse to replace an existing file unless ``force``.

    The text goes to a temporary file in the same directory that is renamed over the target only
    when complete, so a failed or refused write leaves an earlier file intact.

    Raises
    ------
    OutputExistsError
        If ``path`` exists and ``force`` is false.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists; refusing to overwrite it (use --force / force=True)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, file_mode())  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def check_output_dir(
    out: str | os.PathLike[str], *, inputs: Iterable[str | os.PathLike[str]] = (), option: str = "--out"
) -> None:
    """Raise :class:`~pgnn_casadi.errors.ConfigurationError` if replacing ``out`` would lose data.

    Output directories are replaced as a whole (``--force``), so ``out`` must not be an existing
    file, the current directory or one of its parents, or a directory holding one of ``inputs``
    (the job, logs, data or model the command reads). Checked before any work is done.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> check_output_dir(d / "fit", inputs=[d / "job.toml"])  # a new subdirectory: fine
    >>> try:
    ...     check_output_dir(d, inputs=[d / "job.toml"])
    ... except ConfigurationError as exc:
    ...     print(str(exc).split(": ", 1)[1][:45])
    holds the input job.toml; replacing it would
    """
    o = Path(out)
    if o.exists() and not o.is_dir():
        raise ConfigurationError(
            f"{option} {o}: is an existing file, not a directory; the output is a "
            f"directory that replaces what is there. Choose a new directory name"
        )
    ro = o.resolve()
    cwd = Path.cwd().resolve()
    if ro == cwd or ro in cwd.parents:
        raise ConfigurationError(
            f"{option} {o}: is the current directory or one of its parents, which "
            f"would be replaced as a whole; choose a new subdirectory (e.g. "
            f"{option} results_new)"
        )
    for p in inputs:
        rp = Path(p).resolve()
        if rp == ro or ro in rp.parents:
            rel = rp.relative_to(ro) if rp != ro else rp.name
            raise ConfigurationError(
                f"{option} {o}: holds the input {rel}; replacing it would delete the input. Choose another {option}"
            )


def _umask() -> int:
    """The process umask, read without changing it where the system allows (Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: the classic read-by-setting, restored at once
    os.umask(mask)
    return mask


def file_mode(base: int = 0o666) -> int:
    """``base`` with the umask applied: the mode ``open()`` would give a new file (``0o777``: a directory).

    Examples
    --------
    >>> old = os.umask(0o022)
    >>> oct(file_mode()), oct(file_mode(0o777))
    ('0o644', '0o755')
    >>> _ = os.umask(old)
    """
    return base & ~_umask()


# ----------------------------------------------------------------------------- atomic exchange
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2() -> ctypes._CFuncPtr | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2() if sys.platform.startswith("linux") else None


def _exchange(a: Path, b: Path) -> bool:
    """Swap the directory entries ``a`` and ``b`` atomically; ``False`` where the system cannot."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


# ----------------------------------------------------------------------------- output directories
class OutputDir:
    """An output directory built in a hidden sibling and published whole (use as a context manager).

    Parameters
    ----------
    out
        The directory to write (``--out``). A symlink is followed: the result lands in its target.
        Missing parent directories are created.
    force
        Replace an existing non-empty ``out``; without it such an ``out`` is refused before any work.
    inputs
        Files the command reads; an ``out`` that holds one of them is refused
        (:func:`check_output_dir`).
    option
        The option name used in messages (``--out``).

    Notes
    -----
    On entering, the lock ``.NAME.pgnn-lock`` next to ``out`` is taken (non-blocking: a second run
    stops at once with :class:`~pgnn_casadi.errors.OutputBusyError` naming the pid and command of the
    first), leftovers of killed runs are removed, the exists/``--force`` decision is taken and the
    staging directory ``.NAME.pgnn-new-PID`` is created. Everything is written into :attr:`path`.
    Leaving the block normally publishes: the staging directory and ``out`` are exchanged atomically
    and the old result is removed; leaving it by an exception (Ctrl-C included) removes the staging
    directory and leaves ``out`` as it was. Where the file system has no atomic exchange, the old
    ``out`` is renamed aside, the new one renamed in and the old removed; a run killed between those
    two renames leaves the old result aside, and the next run into ``out`` puts it back.

    Examples
    --------
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> with OutputDir(root / "fit") as out:
    ...     _ = (out.path / "report.md").write_text("new")
    >>> (root / "fit" / "report.md").read_text()
    'new'
    >>> try:
    ...     with OutputDir(root / "fit"):
    ...         pass
    ... except OutputExistsError as exc:
    ...     print(str(exc)[-42:])
    or write the result into another directory
    >>> sorted(p.name for p in root.iterdir())  # no lock or staging directory is left behind
    ['fit']
    """

    def __init__(
        self,
        out: str | os.PathLike[str],
        *,
        force: bool = False,
        inputs: Iterable[str | os.PathLike[str]] = (),
        option: str = "--out",
    ) -> None:
        self.given = Path(out)
        self.force = force
        self.option = option
        self._inputs = tuple(inputs)
        self.target = self.given.resolve()
        self._lock_fd: int | None = None
        self._staging: Path | None = None
        self._published = False

    # -- naming
    def _sibling(self, kind: str, pid: int | None = None) -> Path:
        suffix = f"-{pid}" if pid is not None else ""
        return self.target.parent / f".{self.target.name}.pgnn-{kind}{suffix}"

    @property
    def path(self) -> Path:
        """The staging directory to write into (only while the block is open)."""
        if self._staging is None:
            raise RuntimeError("OutputDir.path is only available inside its 'with' block")
        return self._staging

    # -- lock
    def _acquire(self) -> None:
        lock = self._sibling("lock")
        while True:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, file_mode())
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another process"
                os.close(fd)
                raise OutputBusyError(
                    f"{self.option} {self.given}: another run is writing it right now ({holder}); wait "
                    f"for it to finish, or choose another {self.option}"
                ) from None
            try:  # the lock file may have been removed by the run that just finished: lock the new one
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        command = shlex.join(["pgnn-fit", *sys.argv[1:]] if Path(sys.argv[0]).name == "pgnn-fit" else sys.argv)
        info = f"pid {os.getpid()}: {command[:200]}, since {datetime.datetime.now():%Y-%m-%d %H:%M:%S}"
        os.ftruncate(fd, 0)
        os.write(fd, info.encode("utf-8", "replace"))
        self._lock_fd = fd

    def _release(self) -> None:
        if self._lock_fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._sibling("lock"))
        os.close(self._lock_fd)
        self._lock_fd = None

    # -- leftovers of killed runs (we hold the lock: nobody else uses them)
    def _recover(self) -> None:
        prefix = f".{self.target.name}.pgnn-"
        aside = sorted(p for p in self.target.parent.glob(f"{glob_escape(prefix)}old-*") if p.is_dir())
        if not self.target.exists() and not self.target.is_symlink() and aside:
            os.rename(aside[-1], self.target)  # a fallback publication was killed between its renames
        for p in self.target.parent.glob(f"{glob_escape(prefix)}*"):
            if p.name.startswith(f"{prefix}new-") or p.name.startswith(f"{prefix}old-"):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink()

    # -- context protocol
    def __enter__(self) -> OutputDir:
        check_output_dir(self.given, inputs=self._inputs, option=self.option)
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            writable = os.access(parent, os.W_OK | os.X_OK)
        except OSError as exc:
            raise ConfigurationError(
                f"{self.option} {self.given}: cannot create its parent directory {parent} ({exc.strerror}); "
                f"choose another {self.option}"
            ) from None
        if not writable:
            raise ConfigurationError(
                f"{self.option} {self.given}: the directory {parent} is not writable; choose another {self.option}"
            )
        try:
            self._acquire()
        except OSError as exc:
            raise ConfigurationError(
                f"{self.option} {self.given}: cannot create files in {parent} ({exc.strerror}); the directory is not "
                f"writable. Choose another {self.option}"
            ) from None
        try:
            self._recover()
            if self.target.exists() and not self.target.is_dir():
                raise ConfigurationError(
                    f"{self.option} {self.given}: is an existing file, not a directory; choose a new directory name"
                )
            if self.target.is_dir() and any(self.target.iterdir()) and not self.force:
                raise OutputExistsError(
                    f"{self.option} {self.given}: exists and is not empty; use --force to replace it, "
                    f"or write the result into another directory"
                )
            staging = self._sibling("new", os.getpid())
            os.mkdir(staging)  # mode from the umask (tempfile.mkdtemp would make it private)
            self._staging = staging
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            if exc_type is None:
                self._publish()
            elif self._staging is not None:
                shutil.rmtree(self._staging, ignore_errors=True)
        finally:
            self._staging = None
            self._release()

    def _publish(self) -> None:
        staging = self.path
        if not self.target.exists():
            os.rename(staging, self.target)
        elif _exchange(staging, self.target):
            shutil.rmtree(staging, ignore_errors=True)  # now holds the old result
        else:
            aside = self._sibling("old", os.getpid())
            os.rename(self.target, aside)
            os.rename(staging, self.target)
            shutil.rmtree(aside, ignore_errors=True)
        self._published = True


def glob_escape(text: str) -> str:
    """``text`` with glob metacharacters escaped (``[``, ``*``, ``?``)."""
    import glob

    return glob.escape(text)


@contextlib.contextmanager
def output_dir(
    out: str | os.PathLike[str] | OutputDir,
    *,
    force: bool = False,
    inputs: Iterable[str | os.PathLike[str]] = (),
    option: str = "--out",
) -> Iterator[Path]:
    """The directory to write a result into: publish it whole, or write into a caller's open one.

    A writer (``save_model``, ``write_outputs``, ``export``, ...) calls this with the ``out`` it was
    given. A path opens an :class:`OutputDir` (locked, built aside, published at the end of the block);
    an open :class:`OutputDir` (a command that took the lock before its long computation) yields its
    staging directory and leaves the publication to its owner.

    Examples
    --------
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> with OutputDir(root / "model") as od:
    ...     with output_dir(od) as d:
    ...         _ = (d / "a.json").write_text("{}")
    ...     print((root / "model").exists())
    False
    >>> (root / "model" / "a.json").exists()
    True
    """
    if isinstance(out, OutputDir):
        yield out.path
        return
    with OutputDir(out, force=force, inputs=inputs, option=option) as od:
        yield od.path


# ----------------------------------------------------------------------------- temporaries
_PRIVATE_TEMP: Path | None = None


def private_temp_dir() -> Path:
    """A directory of this process under the system temp directory, for compiler temporaries.

    Created on first use (one per process). CasADi removes its own temporaries when their Function
    is destroyed; the directory of a process that has ended (and whatever a killed one left in it)
    is removed when the next process creates its own.
    """
    global _PRIVATE_TEMP
    if _PRIVATE_TEMP is not None and _PRIVATE_TEMP.is_dir():
        return _PRIVATE_TEMP
    root = Path(tempfile.gettempdir())
    uid = os.getuid() if hasattr(os, "getuid") else 0
    for stale in root.glob(f"pgnn_casadi-{uid}-*"):
        try:
            pid = int(stale.name.rsplit("-", 1)[1])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(stale, ignore_errors=True)
        except (ValueError, PermissionError, OSError):
            continue
    path = root / f"pgnn_casadi-{uid}-{os.getpid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    _PRIVATE_TEMP = path
    return path


# ---------------------------------------------------------------------- C prelude
#: C prelude of the toolkit's compiled CasADi Functions: ``fmax``/``fmin`` as inline code.
#:
#: CasADi's generated C evaluates them through the C library (``casadi_fmax`` calls ``fmax``): at
#: ``-O2`` without ``-ffinite-math-only`` the compiler keeps a call per operation, and the plant's
#: right-hand side has about 50 (valve clamps, the stick band, the cavitation fade), 250 per Merson
#: step. The inline versions keep the library's semantics (a NaN argument gives the other one; the
#: sign of a zero as glibc orders it), so results are bit for bit those of the library
#: (``tests/test_cprelude.py``); the realistic rig's closed loop runs in 12 % less time. The
#: simulator's JIT force-includes it (``-include``, :func:`prelude_header`); the identification's
#: cached libraries carry it at the top of their source.
#: Compiler flags every compiled Function of the toolkit gets (the simulator's JIT and the
#: identification's cached libraries) that change how the code is called, not one number:
#: ``-fno-semantic-interposition`` lets the library call its own helpers (``casadi_copy``,
#: ``casadi_sign``, ...) directly instead of through its PLT (0.61 of the run time on the realistic
#: rig's closed loop, bit for bit the same; ``tests/test_cprelude.py``).
SAME_NUMBERS_CFLAGS: tuple[str, ...] = ("-fno-semantic-interposition",)

MINMAX_PRELUDE = """\
/* pgnn-casadi prelude: fmax/fmin inline, with the C library's semantics (NaN gives the other). */
#include <math.h>
static inline double pgnn_fmax(double x, double y) { return (x > y || y != y) ? x : y; }
static inline double pgnn_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
#define fmax(x, y) pgnn_fmax((x), (y))
#define fmin(x, y) pgnn_fmin((x), (y))
"""


def prelude_header() -> Path:
    """:data:`MINMAX_PRELUDE` as a header file in this process's :func:`private_temp_dir` (written once).

    Its name carries a hash of its content, so a changed prelude is a new file.

    >>> prelude_header().read_text(encoding="utf-8") == MINMAX_PRELUDE
    True
    """
    digest = hashlib.sha256(MINMAX_PRELUDE.encode()).hexdigest()[:12]
    path = private_temp_dir() / f"pgnn_prelude_{digest}.h"
    if not path.is_file():
        # a unique part file per writer, then an atomic rename: threads that compile at once
        # never read half a header nor rename each other's part
        fd, part = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(MINMAX_PRELUDE)
        os.replace(part, path)
    return path

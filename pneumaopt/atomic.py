"""Writes that never tear: every file the workbench writes for the user goes through this module.

A file is written to a temporary file in the **same folder** (so the final rename never crosses a
file system), flushed and ``fsync``-ed, then moved over the target with :func:`os.replace` (atomic
on POSIX and Windows), and the folder is ``fsync``-ed so the rename itself survives a power cut.
A reader therefore sees either the old complete file or the new complete file, never a mixture: a
writer killed with SIGKILL or a disk that fills up leaves the previous file as it was.

The API (small on purpose)::

    from pneumaopt import atomic
    atomic.write_text(path, text)              # str  -> file (UTF-8, '\\n' line ends by default)
    atomic.write_bytes(path, data)             # bytes -> file
    with atomic.replacing(path) as tmp:        # anything that saves to a path: matplotlib, pandas...
        fig.savefig(tmp, format="png")         #   write to tmp; it replaces path when the block ends
    atomic.save_figure(fig, path, dpi=110)     # the common case of the above (format from path's suffix)

Decisions
---------
- The temporary file is ``.<name>.<random>.tmp`` beside the target: hidden, and its suffix is
  ``.tmp``, so nothing that looks for ``*.csv``, ``*.toml`` or ``*.png`` takes it for the file.  On
  any error (an exception in the block, ``OSError`` from the disk) it is removed; only a killed
  process (SIGKILL, power cut) can leave one behind, and the target is intact then too.  Such a
  leftover is never cleaned up automatically (another writer may own it); it is safe to delete.
- Because the temporary name ends in ``.tmp``, code that infers a format from the file name must be
  told the format (``fig.savefig(tmp, format=...)``); :func:`save_figure` does it.
- Permissions are those of a normal new file: ``0o666`` less the umask (the temporary file is
  created with :func:`os.open` and mode ``0o666``, so the kernel applies the umask), not the
  ``0o600`` of :func:`tempfile.mkstemp`.  An existing target's mode is not copied.
- Symbolic links: the target path is resolved first, so writing through a link replaces the file it
  points to and keeps the link.
- Failures raise :class:`~pneumaopt.errors.OutputError` (a :class:`~pneumaopt.errors.DataError`: the
  command line prints one line and exits with status 2) naming the file, the reason (e.g. "No space
  left on device") and that the previous file is unchanged.  The folder must exist (callers create it).
- Append-only files (the tuning journal, one ``fsync`` per line) are not written through here: an
  append never overwrites good data, and the journal's reader drops a torn last line.
"""
from __future__ import annotations

import contextlib
import errno
import os
import secrets
from pathlib import Path
from typing import Iterator

from .errors import OutputError

__all__ = ["write_text", "write_bytes", "replacing", "save_figure", "fsync_dir", "CHUNK"]

#: bytes handed to the operating system per ``os.write`` call
CHUNK = 1 << 20


def _target(path) -> Path:
    p = Path(path)
    try:
        if p.is_symlink():
            p = p.resolve()
    except OSError:
        pass
    if p.is_dir():
        raise OutputError(f"cannot write '{p}': it is a folder, not a file. Give a file name.")
    return p


def _fail(target: Path, exc: OSError, existed: bool) -> OutputError:
    reason = exc.strerror or str(exc)
    kept = "the previous file is unchanged" if existed else "no file was written"
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        fix = "Free space on that disk or write to another folder."
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        fix = "Choose a folder you are allowed to write to."
    elif exc.errno == errno.ENOENT:
        fix = "Create the folder first or choose an existing one."
    elif exc.errno == errno.EISDIR:
        fix = "The path is a folder; give a file name."
    else:
        fix = "Check the path, the free space and the permissions."
    return OutputError(f"cannot write '{target}': {reason}; {kept}. {fix}")


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries to disk (after a rename or a new file in it); a no-op where folders
    cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows, where folders cannot be opened: the rename is already durable enough
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _create_temp(target: Path) -> tuple[Path, int]:
    for _ in range(100):
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            return tmp, os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary file name", str(target))


def _discard(tmp: Path) -> None:
    with contextlib.suppress(OSError):
        os.unlink(tmp)


@contextlib.contextmanager
def _discarded_on_error(tmp: Path, target: Path, existed: bool) -> Iterator[None]:
    """Any exception in the block removes ``tmp``; an ``OSError`` becomes :class:`OutputError`."""
    try:
        yield
    except OSError as exc:
        _discard(tmp)
        raise _fail(target, exc, existed) from None
    except BaseException:
        _discard(tmp)
        raise


def _install(tmp: Path, target: Path, existed: bool, body) -> None:
    """Run ``body`` (which writes and flushes ``tmp``), rename ``tmp`` over ``target`` and flush the
    folder; on any failure ``tmp`` is removed and an ``OSError`` becomes :class:`OutputError`."""
    with _discarded_on_error(tmp, target, existed):
        body()
        os.replace(tmp, target)
    fsync_dir(target.parent)


@contextlib.contextmanager
def replacing(path) -> Iterator[Path]:
    """Context manager: yields a temporary path in the target's folder; when the block ends without
    an exception, the temporary file is flushed to disk and renamed over ``path``.

    path : str or Path — the file to write (its folder must exist)

    The temporary file exists (empty) when the block starts; write it by path (it ends in ``.tmp``:
    give formats explicitly).  An exception in the block removes it and propagates; an ``OSError``
    becomes :class:`OutputError`.
    """
    target = _target(path)
    existed = target.exists()
    try:
        tmp, fd = _create_temp(target)
        os.close(fd)
    except OSError as exc:
        raise _fail(target, exc, existed) from None
    with _discarded_on_error(tmp, target, existed):
        yield tmp

    def flush() -> None:
        fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_BINARY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    _install(tmp, target, existed, flush)


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see the module doc).  Returns ``Path(path)``."""
    target = _target(path)
    existed = target.exists()
    view = memoryview(bytes(data) if not isinstance(data, (bytes, bytearray, memoryview)) else data)
    try:
        tmp, fd = _create_temp(target)
    except OSError as exc:
        raise _fail(target, exc, existed) from None

    def fill() -> None:
        try:
            done = 0
            while done < len(view):
                done += os.write(fd, view[done:done + CHUNK])
            os.fsync(fd)
        finally:
            os.close(fd)
    _install(tmp, target, existed, fill)
    return Path(path)


def write_text(path, text: str, *, encoding: str = "utf-8", newline: str = "\n") -> Path:
    """Write ``text`` to ``path`` atomically; ``'\\n'`` in ``text`` becomes ``newline``.  Returns
    ``Path(path)``."""
    if newline != "\n":
        text = text.replace("\n", newline)
    return write_bytes(path, text.encode(encoding))


def save_figure(fig, path, **savefig_kwargs) -> Path:
    """Save a matplotlib figure atomically; the format comes from ``path``'s suffix unless
    ``format=`` is given.  Returns ``Path(path)``."""
    fmt = savefig_kwargs.pop("format", None) or Path(path).suffix.lstrip(".").lower() or "png"
    with replacing(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig_kwargs)
    return Path(path)

"""Files cellenv writes: exclusive temporary files, atomic replacement, one owner per run directory.

* :func:`temp_path` creates a new, empty temporary file in the target's own folder with
  ``O_CREAT | O_EXCL`` (``tempfile.mkstemp``): a unique name, never an existing file and never
  through a planted symlink; :func:`atomic_write_text` writes through it and renames it onto the
  target (``os.replace`` replaces a symlink itself, never the file it points to).
* :class:`RunLock` is an exclusive ``flock`` on ``DIR/.cellenv.lock``: one run owns a directory
  while it writes there; a second one is refused with :class:`DirectoryBusy`.
* :func:`clean_stale_temps` removes what a killed writer left in a directory it owned (the
  temporary names of this module, of checkpoint saves and of the ``.rrd`` compaction).
* :func:`os_error_text` is the one-line message of an ``OSError``, naming the path.
"""
from __future__ import annotations

import errno
import fnmatch
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

#: the name of the lock file in a run directory
LOCK_NAME = ".cellenv.lock"
#: temporary names cellenv's writers use; a killed writer may leave them behind
STALE_PATTERNS = (".*.cellenv-tmp", ".*.cellenv-tmp.*", ".checkpoint-*.npz", ".*.compact.rrd",
                  ".cellenv-write-test")


class DirectoryBusy(ValueError):
    """Another process holds the directory's lock (another run is writing there)."""


def os_error_text(e: OSError, path=None) -> str:
    """``PATH: reason`` for an OSError (one line), ``path`` if the error names none."""
    where = e.filename if getattr(e, "filename", None) else path
    reason = e.strerror or str(e) or type(e).__name__
    return f"{where}: {reason}" if where is not None else reason


def temp_path(target, suffix: str = "") -> Path:
    """A new empty file beside ``target``, created exclusively (``.NAME.XXXX.cellenv-tmp[suffix]``)."""
    target = Path(target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".cellenv-tmp" + suffix,
                                   dir=os.fspath(target.parent) or ".")
    except OSError as e:
        raise _renamed(e, target) from None
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)              # mkstemp's 0600 → the permissions of any new file
    return Path(tmp)


def _renamed(e: OSError, target) -> OSError:
    """``e`` naming ``target`` (the file the caller asked for) instead of a temporary name."""
    return type(e)(e.errno, e.strerror or str(e), os.fspath(target))


@contextmanager
def removed_on_failure(tmp, target):
    """The block writes the temporary file ``tmp`` (and renames it onto ``target``); if it raises,
    ``tmp`` is removed and the error re-raised, an ``OSError`` naming ``target`` (the file the caller
    asked for) instead of ``tmp``."""
    try:
        yield tmp
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and e.errno is not None:
            raise _renamed(e, target) from None
        raise


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` through an exclusive temporary file in its folder, then rename.

    On failure the temporary file is removed and the old ``path`` is left as it was."""
    path = Path(path)
    tmp = temp_path(path)
    with removed_on_failure(tmp, path):
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)


def rewrite_in_place(path, text: str) -> None:
    """Overwrite the regular file ``path`` (not through a symlink) with ``text``: the last resort
    when no space is left for a temporary file.  Not atomic."""
    fd = os.open(path, os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", os.fspath(path))
        os.ftruncate(fd, 0)
        data = text.encode()
        while data:
            data = data[os.write(fd, data):]
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_entry(path) -> None:
    """Remove ``path``: a symlink or file is unlinked (a symlink's target is never touched), a
    folder removed with its contents; missing is fine."""
    import shutil
    p = Path(path)
    if p.is_symlink() or (p.exists() and not p.is_dir()):
        p.unlink()
    elif p.is_dir():
        shutil.rmtree(p)


def clean_stale_temps(folder) -> list[str]:
    """Remove the temporary files of killed cellenv writers from ``folder`` (not recursive; a
    symlink is unlinked, not followed); returns the names removed."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for n in names:
        if any(fnmatch.fnmatchcase(n, pat) for pat in STALE_PATTERNS):
            p = os.path.join(folder, n)
            try:
                st = os.lstat(p)
                if stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode):
                    os.unlink(p)
                    removed.append(n)
            except OSError:
                pass
    return removed


class RunLock:
    """An exclusive, non-blocking ``flock`` on ``DIR/.cellenv.lock``, held until :meth:`release`
    (or the process ends: the kernel drops it, so a killed run never leaves a stale lock)."""

    def __init__(self, folder, what: str = "--out"):
        import fcntl
        self.folder = Path(folder)
        path = self.folder / LOCK_NAME
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            self.fd = os.open(path, flags, 0o644)
        except OSError as e:
            raise ValueError(f"{what} {self.folder} is invalid: cannot create its lock file "
                             f"({os_error_text(e, path)})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = ""
            try:
                holder = os.pread(self.fd, 64, 0).decode("ascii", "replace").strip()
            except OSError:
                pass
            if e.errno in (errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOLCK):
                import warnings                  # e.g. Lustre mounted without flock: run unlocked, say so
                warnings.warn(f"{what} {self.folder}: this filesystem cannot lock files ({os_error_text(e)}); "
                              f"nothing stops a second run on the same directory", RuntimeWarning, stacklevel=2)
                return
            os.close(self.fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise DirectoryBusy(f"{what} {self.folder} is in use by another cellenv run"
                                    f"{f' (pid {holder})' if holder.isdigit() else ''}: allowed is a directory "
                                    f"no other run is writing to (wait for it to end, or pick another)") from None
            raise ValueError(f"{what} {self.folder}: cannot lock it ({os_error_text(e, path)})") from None
        try:
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, str(os.getpid()).encode(), 0)
        except OSError:
            pass                                # the pid is only a hint in the message above

    @staticmethod
    def held(folder) -> bool:
        """Whether another process holds ``folder``'s lock now (False if there is none)."""
        import fcntl
        path = Path(folder) / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            return False
        except OSError:
            return True
        finally:
            os.close(fd)

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

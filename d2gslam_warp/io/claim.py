"""Output folders owned by one command at a time.

Every command that writes into a folder (``run``, ``render``, ``mesh``, ``generate``, ``demo``)
first claims it: it holds an exclusive lock on ``FOLDER/.d2gslam.lock`` (an OS file lock, so a
killed process releases it) for as long as it works, and a second command given the same folder
is refused at once with one line naming the folder and the command that holds it. The lock file
is removed when the command ends.

:func:`claim_folder` is the claim alone (``run``, whose folder holds its checkpoint, and ``mesh``,
which adds files to a run directory); :func:`fresh_output` also writes the whole output into a
hidden sibling folder that replaces the claimed one only when the command succeeds, so that a
failed or interrupted command leaves nothing behind (``render``, ``generate``).
"""

import os
import shutil
import sys
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from d2gslam_warp.errors import InputError

LOCK_NAME = ".d2gslam.lock"
"""The lock file inside a claimed folder."""

if sys.platform == "win32":
    import msvcrt

    def _try_lock(fd: int) -> bool:
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
else:
    import fcntl

    def _try_lock(fd: int) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        return True


def _holder(lock: Path) -> str:
    """What the lock file says of the command that holds it ("'run', pid 123"), or "" unreadable."""
    try:
        command, _, pid = lock.read_text(encoding="utf-8").strip().partition(" ")
    except (OSError, UnicodeDecodeError):
        return ""
    return f" ('{command}', pid {pid})" if command and pid.isdigit() else ""


def _lock(folder: Path, command: str) -> int:
    """Create the folder if needed and take its lock; returns the lock's descriptor."""
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file, not a folder")
    lock = folder / LOCK_NAME
    while True:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:
            continue  # the folder was removed between the two calls by a command that failed
        except OSError as exc:
            raise InputError(f"{folder}: cannot write there ({exc.strerror})") from None
        if not _try_lock(fd):
            os.close(fd)
            raise InputError(f"{folder}: in use by another d2gslam command{_holder(lock)}; wait for it to end "
                             "or choose another folder")
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{command} {os.getpid()}\n".encode())
            return fd
        os.close(fd)  # its holder removed that lock file as it ended: take the new one


def _unlock(folder: Path, fd: int) -> None:
    (folder / LOCK_NAME).unlink(missing_ok=True)
    os.close(fd)


def _missing_parents(folder: Path) -> list[Path]:
    """The folder and those of its parents that do not exist, innermost first."""
    return [p for p in (folder, *folder.parents) if not p.exists()]


def _is_empty(folder: Path) -> bool:
    return all(p.name == LOCK_NAME for p in folder.iterdir())


@contextmanager
def claim_folder(folder: str | os.PathLike, command: str, fresh: bool, hint: str = "") -> Iterator[Path]:
    """Own ``folder`` for the block.

    Args:
        folder: the output folder (created, with its parents, if missing).
        command: the command's name, written into the lock for the message another command gets.
        fresh: the folder must be empty (or missing); when the block fails and left nothing in
            it, the folders created here are removed again. Otherwise it must exist already.
        hint: appended to the "not empty" message (what else the user can do).

    Raises:
        InputError: the folder is a file, cannot be created, is in use by another command,
            holds files (``fresh``) or does not exist (not ``fresh``).
    """
    folder = Path(folder)
    if not fresh and not folder.is_dir():
        raise InputError(f"{folder}: folder not found")
    created = _missing_parents(folder)
    fd = _lock(folder, command)
    try:
        if fresh and not _is_empty(folder):
            raise InputError(f"{folder}: output folder exists and is not empty; choose another folder or remove it"
                             f"{hint}")
        yield folder
    except BaseException:
        _unlock(folder, fd)
        fd = None
        for path in created:
            if path.is_dir() and not any(path.iterdir()):
                path.rmdir()
        raise
    finally:
        if fd is not None:
            _unlock(folder, fd)


@contextmanager
def fresh_output(folder: str | os.PathLike, command: str) -> Iterator[Path]:
    """Claim ``folder`` (which must be missing or empty) and yield a hidden sibling folder to
    write into; when the block ends without error the sibling becomes ``folder``, otherwise it is
    removed and ``folder`` is left as it was (the folders created here are removed).

    Raises:
        InputError: as :func:`claim_folder` with ``fresh``.
    """
    folder = Path(folder)
    with claim_folder(folder, command, fresh=True):
        tmp = folder.parent / f".{folder.name}.{uuid.uuid4().hex[:12]}.partial"
        tmp.mkdir()  # not tempfile.mkdtemp: the output gets the user's usual permissions, not 0700
        try:
            yield tmp
            (folder / LOCK_NAME).unlink()
            folder.rmdir()
            try:
                os.rename(tmp, folder)
            except OSError:
                raise InputError(f"{folder}: claimed by another command while this one finished; its output "
                                 "is discarded") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

"""Write datasets so that an interrupted or failing run never leaves one half-written.

Every command that creates or changes a dataset works in a staging folder beside the target and,
only once it has finished, swaps the staging folder into place with one atomic ``renameat2``
exchange (two renames where the kernel lacks it). Ctrl-C, an exception or ``kill -9`` before the
swap leave the target exactly as it was; a staging folder left by ``kill -9`` is removed by the
next run.
"""

from __future__ import annotations

import ctypes
import errno
import logging
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

log = logging.getLogger(__name__)

_STAGING_MARK = ".staging-"
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> None:
    """Atomically swap two existing paths (Linux renameat2), else fall back to two renames."""
    libc = ctypes.CDLL(None, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is not None:
        rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
        if rc == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            raise OSError(err, os.strerror(err), str(a))
    backup = b.with_name(b.name + ".old")
    os.rename(b, backup)
    os.rename(a, b)
    os.rename(backup, a)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(target: Path) -> None:
    """Remove staging folders of ``target`` whose writing process is gone (left by kill -9)."""
    parent = target.parent
    if not parent.is_dir():
        return
    for p in parent.glob(f".{target.name}{_STAGING_MARK}*"):
        try:
            pid = int(p.name.rsplit("-", 1)[-1])
        except ValueError:
            continue
        if not _pid_alive(pid):
            log.info("removing stale staging folder %s", p)
            shutil.rmtree(p, ignore_errors=True)


def staging_path(target: Path) -> Path:
    return target.parent / f".{target.name}{_STAGING_MARK}{os.getpid()}"


def copy_dataset(src: Path, dst: Path, link_videos: bool = True) -> None:
    """Copy a dataset folder; video files are hard-linked (never rewritten, so sharing is safe)."""

    def _copy(s: str, d: str) -> None:
        if link_videos and s.endswith(".mp4"):
            try:
                os.link(s, d)
                return
            except OSError:
                pass
        shutil.copy2(s, d)

    shutil.copytree(src, dst, copy_function=_copy)


@contextmanager
def staged_dataset(target: str | Path, *, copy_from: str | Path | None = None, overwrite: bool = False) -> Iterator[Path]:
    """Yield a staging folder that replaces ``target`` when the block finishes without error.

    ``copy_from``: start the staging folder as a copy of this dataset (to modify one), otherwise
    the staging folder does not exist yet (so ``LeRobotDataset.create`` can make it).
    ``overwrite``: allow replacing an existing ``target`` that is not ``copy_from``.
    """
    target = Path(target).absolute()
    if target.exists() and not overwrite and (copy_from is None or Path(copy_from).absolute() != target):
        raise FileExistsError(f"{target} already exists; pass --overwrite to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(target)
    stage = staging_path(target)
    shutil.rmtree(stage, ignore_errors=True)
    if copy_from is not None:
        copy_dataset(Path(copy_from), stage)
    try:
        yield stage
        if not stage.exists():
            raise RuntimeError(f"nothing was written to the staging folder {stage}")
        if target.exists():
            _exchange(stage, target)
            shutil.rmtree(stage)
        else:
            os.rename(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise

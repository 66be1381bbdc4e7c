"""Atomic file output: write to a temp file beside the target, then rename, so a failed run leaves nothing half-written."""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from typing import IO, Iterator


def output_target(path: str | os.PathLike) -> str:
    """The file a write to `path` lands in: `path` itself, or the file a symlink at `path` points to
    (a symlinked output stays a symlink; its target is written)."""
    path = os.fspath(path)
    return os.path.realpath(path) if os.path.islink(path) else path


def _writable(path: str) -> bool:
    """Whether an existing file may be replaced: writable for us and, as root (for whom os.access is
    always true), not marked read-only in its mode bits."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return True
    return os.access(path, os.W_OK) and bool(mode & 0o222)


def check_output(path: str | os.PathLike, label: str = "") -> None:
    """UserError (one line) unless `path` can be written: its folder exists, it is not a folder, an
    existing file there is not read-only. Run before the work so that nothing is computed for nothing."""
    from holeopt.errors import UserError

    shown = f"{label} {os.fspath(path)}".strip()
    target = output_target(path)
    folder = os.path.dirname(os.path.abspath(target))
    if os.path.isdir(target):
        raise UserError(f"{shown}: is a folder; give a file name for the output")
    if not os.path.isdir(folder):
        raise UserError(f"{shown}: folder {folder} does not exist; create it or choose another output path")
    if os.path.exists(target) and not _writable(target):
        raise UserError(f"{shown}: the file is read-only; make it writable or choose another output path")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{shown}: cannot write into folder {folder} (no permission); choose another output path")


def check_outputs(outputs: Mapping[str, str | os.PathLike | None], inputs: Mapping[str, str | os.PathLike | None] = {}) -> None:
    """Before any work: every output (label -> path; None: not asked for) can be written (`check_output`),
    none of them is one of the `inputs` (label -> path; paths that do not exist are ignored), and no two
    outputs are the same file. Symlinks and hard links count as the file they reach."""
    from holeopt.errors import UserError

    def same(a: str, b: str) -> bool:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        try:
            return os.path.samefile(a, b)
        except OSError:
            return False

    seen: list[tuple[str, str]] = []
    for label, path in outputs.items():
        if path is None:
            continue
        path = os.fspath(path)
        for in_label, in_path in inputs.items():
            if in_path is not None and os.path.exists(os.fspath(in_path)) and same(path, os.fspath(in_path)):
                raise UserError(f"{label} {path}: is the input {in_label} {os.fspath(in_path)}; it would be "
                                f"overwritten, choose another output path")
        for other_label, other in seen:
            if same(path, other):
                raise UserError(f"{label} {path}: is the same file as {other_label} {other}; give each output its own path")
        check_output(path, label)
        seen.append((label, path))


def _write_error(path: str, exc: OSError):
    from holeopt.errors import UserError

    why = exc.strerror or str(exc)
    hint = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is used up",
            errno.EROFS: "the file system is read-only", errno.EACCES: "no permission",
            errno.EPERM: "no permission", errno.EISDIR: "it is a folder"}.get(exc.errno or 0)
    return UserError(f"{path}: cannot write ({why}{'; ' + hint if hint and hint not in why.lower() else ''}); "
                     f"nothing was written there (an earlier file of that name is kept)")


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open a temp file next to `path`; on success it replaces `path`, on an exception it is removed.

    A symlink at `path` stays: its target is replaced. A folder, a read-only file, a missing folder or
    a failed write (full disk, read-only file system) is a one-line UserError; the old file is kept.
    """
    shown = os.fspath(path)
    check_output(shown)
    path = output_target(shown)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise _write_error(shown, exc) from None
    try:
        try:
            with os.fdopen(fd, mode, encoding=None if "b" in mode else encoding, newline=None if "b" in mode else "\n") as handle:
                yield handle
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual mode
            os.replace(tmp, path)
        except OSError as exc:
            raise _write_error(shown, exc) from None
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_open(path, "w") as handle:
        handle.write(text)


def read_input(path: str | os.PathLike, what: str) -> bytes:
    """The bytes of an input file; a one-line UserError naming `what` (e.g. "an STL file") when it is
    missing, a folder or unreadable."""
    from holeopt.errors import UserError

    path = os.fspath(path)
    if not os.path.exists(path):
        raise UserError(f"{path}: no such file; give the path of {what}")
    if os.path.isdir(path):
        raise UserError(f"{path}: is a folder; give the path of {what}")
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror or exc}); check the file's permissions") from None


def read_input_text(path: str | os.PathLike, what: str, strict: bool = False) -> str:
    """`read_input` decoded as UTF-8 (a BOM dropped). Undecodable bytes are replaced, or with `strict`
    (settings files, whose every character matters) a one-line UserError saying where the first one is."""
    data = read_input(path, what)
    if not strict:
        return data.decode("utf-8-sig", errors="replace")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        from holeopt.errors import UserError

        line = data[: exc.start].count(b"\n") + 1
        raise UserError(f"{os.fspath(path)}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); "
                        f"save {what} as UTF-8") from None

"""The batch's one planner: what every input becomes, for every executor.

A batch is planned into :class:`Task` s (an input and where its output goes) and
records decided upfront, whatever then runs the tasks (``--jobs``, ``--server`` or
``--cluster``). :func:`plan` makes the three decisions: the output name from ``--name``
(and the output format, sniffed from the input's first bytes), an output that would
replace its input or that another input already claimed fails, and an existing output
is skipped unless ``--overwrite``.

Files are reached through a :class:`LocalFiles` (local paths, pathlib) or a
:class:`Files` (local paths and fsspec URLs such as ``s3://`` or ``memory://``, for
``--cluster``); both are picklable and stateless, so that workers receive them as is.
"""

from __future__ import annotations

import hashlib
import posixpath
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from retarget.cli.options import CANONICAL_EXTENSION, RetargetOptions, format_from_suffix
from retarget.imageio import sniff_format, write_bytes_atomically

__all__ = [
    "Files",
    "Found",
    "LocalFiles",
    "Location",
    "Task",
    "fill_name",
    "inside",
    "is_url",
    "locate",
    "make_record",
    "plan",
]


@dataclass(frozen=True)
class Task:
    """One input of a batch and where its output goes.

    ``output`` is None when the output name needs the output size (``{width}`` /
    ``{height}`` with ``--aspect``): the worker names the file once it knows the size.
    """

    source: str
    output: str | None
    directory: str
    pattern: str
    fields: dict[str, str] = field(default_factory=dict)
    format: str = "png"
    overwrite: bool = False


@dataclass(frozen=True)
class Found:
    """An input file and the sub-folder (posix, "" for none) of its output."""

    source: str
    relative: str


def fill_name(pattern: str, fields: dict[str, str], width: int | str, height: int | str) -> str:
    """The output file name from ``--name`` and the fields of one image."""
    return pattern.format(**fields, width=width, height=height)


def make_record(source: str, output: str | None, status: str, **values: Any) -> dict[str, Any]:
    """A report line: ``input``, ``output``, ``status``, sizes, timings, energy, error."""
    record: dict[str, Any] = {
        "input": source, "output": output, "status": status, "input_size": None,
        "output_size": None, "timings": None, "energy": None, "error": None,
    }
    record.update(values)
    return record


def inside(path: str, folder: str) -> bool:
    """Whether the posix ``path`` is ``folder`` or below it."""
    return path == folder or path.startswith(folder.rstrip("/") + "/")


# ------------------------------------------------------------------------ locations


def is_url(text: str) -> bool:
    """Whether ``text`` is an fsspec URL rather than a local path."""
    return "://" in text or "::" in text


@dataclass(frozen=True)
class Location:
    """A path or URL as the user spelled it and its fsspec filesystem."""

    text: str
    fs: Any
    path: str  # the filesystem's path: protocol stripped, normalised

    @property
    def local(self) -> bool:
        from fsspec.implementations.local import LocalFileSystem

        return isinstance(self.fs, LocalFileSystem)

    @property
    def protocol(self) -> str:
        protocol = self.fs.protocol
        return protocol if isinstance(protocol, str) else protocol[0]

    def child(self, relative: str) -> str:
        """The display name (path or URL) of ``relative`` (posix) under this location."""
        if not relative:
            return self.text
        if is_url(self.text):
            return self.text.rstrip("/") + "/" + relative
        return str(Path(self.text) / relative)

    def child_path(self, relative: str) -> str:
        """The filesystem's path of ``relative`` (posix) under this location."""
        return posixpath.normpath(posixpath.join(self.path, relative)) if relative else self.path

    def key(self, path: str | None = None, *, resolve: bool = True) -> str:
        """A comparable identity of ``path`` (default: this location) on its filesystem:
        protocol and normalised path, or the real path of a local file (``resolve``)."""
        path = self.path if path is None else path
        if resolve and self.local:
            return Path(path).resolve().as_posix()
        return f"{self.protocol}://{posixpath.normpath(path)}"


def locate(text: str) -> Location:
    """The :class:`Location` of a path or URL (needs fsspec)."""
    import fsspec

    try:
        fs, path = fsspec.core.url_to_fs(text)
    except ImportError as error:  # the protocol's package is missing, e.g. s3fs
        raise ValueError(f"{text}: {error}") from None
    path = path.rstrip("/") or "/"
    return Location(text, fs, path)


@dataclass(frozen=True)
class LocalFiles:
    """Reading and writing a batch's files: local paths, through pathlib.

    Outputs are written whole (:func:`retarget.imageio.write_bytes_atomically`: temp
    file, rename, folder fsync), their folders created as needed. Instances are equal
    and stateless, so workers can cache by them.
    """

    def _remote(self, path: str) -> Location | None:
        """The location of a path that is not read through pathlib (none here)."""
        return None

    def key(self, path: str) -> str:
        """A comparable identity of a file, for collisions and replaced inputs."""
        where = self._remote(path)
        return Path(path).resolve().as_posix() if where is None else where.key()

    def head(self, path: str, size: int = 16) -> bytes:
        """The first ``size`` bytes of a file; empty if it cannot be read."""
        where = self._remote(path)
        try:
            if where is None:
                with open(path, "rb") as handle:
                    return handle.read(size)
            with where.fs.open(where.path, "rb") as handle:
                return handle.read(size)
        except OSError:
            return b""

    def exists(self, path: str) -> bool:
        where = self._remote(path)
        return Path(path).exists() if where is None else where.fs.exists(where.path)

    def read(self, path: str) -> bytes:
        where = self._remote(path)
        return Path(path).read_bytes() if where is None else where.fs.cat_file(where.path)

    def write(self, path: str, payload: bytes) -> None:
        """Write a file whole: temp + rename on local disks, one put on object stores."""
        where = self._remote(path)
        if where is not None and not where.local:
            where.fs.pipe_file(where.path, payload)
            return
        target = Path(path if where is None else where.path)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomically(target, payload)

    def join(self, folder: str, relative: str) -> str:
        """The path or URL of ``relative`` (posix, may be "") under ``folder``."""
        if is_url(folder):
            return folder.rstrip("/") + "/" + relative if relative else folder
        return str(Path(folder) / relative)


@dataclass(frozen=True)
class Files(LocalFiles):
    """Local paths and fsspec URLs (``--cluster``): URLs go through their filesystem."""

    def _remote(self, path: str) -> Location | None:
        return locate(path) if is_url(path) else None


# -------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class _Prepared:
    """One input with the lookups that can run ahead in threads done."""

    found: Found
    fmt: str
    fields: dict[str, str]
    directory: str
    output: str | None
    output_key: str | None
    source_key: str
    exists: bool


def plan(found: Iterable[Found | dict[str, Any]], options: RetargetOptions, *, out_dir: str,
         pattern: str, overwrite: bool, files: LocalFiles, threads: int = 1,
         ahead: int = 1) -> Iterator[Task | dict[str, Any]]:
    """Name every output, skip existing ones and refuse collisions, lazily.

    Parameters
    ----------
    found : iterable of Found or dict
        The inputs; records (bad inputs) pass through in order.
    options : RetargetOptions
        The target and the output format.
    out_dir, pattern, overwrite
        ``--out-dir``, ``--name`` and ``--overwrite``.
    files : LocalFiles
        How to reach the inputs and outputs.
    threads, ahead : int, optional
        Threads doing the per-input lookups (the format sniff, the ``exists`` check)
        ahead of the consumer, and how many inputs they may be ahead (remote
        filesystems: their round trips overlap).

    Yields
    ------
    Task or dict
        A task to run, or the record of an input decided here (failed or skipped).

    Notes
    -----
    The state kept per input is a 16-byte digest and the source's name per claimed
    output (for the collision check), so a streamed listing is never held whole.
    """
    needs_size = options.size is None and re.search(r"\{(width|height)[^}]*\}", pattern)
    claimed: dict[bytes, str] = {}

    def prepare(item: Found | dict[str, Any]) -> _Prepared | dict[str, Any]:
        if isinstance(item, dict):
            return item
        fmt = options.format or _input_format(files, item.source)
        name = PurePosixPath(item.source)
        ext = name.suffix.lstrip(".")
        if format_from_suffix(ext) != fmt:
            ext = CANONICAL_EXTENSION[fmt]
        fields = {"stem": name.stem, "ext": ext, "format": fmt,
                  "aspect": options.target_label}
        directory = files.join(out_dir, item.relative)
        output = output_key = None
        exists = False
        if not needs_size:
            width, height = options.size or ("", "")
            output = files.join(directory, fill_name(pattern, fields, width, height))
            output_key = files.key(output)
            exists = not overwrite and files.exists(output)
        return _Prepared(item, fmt, fields, directory, output, output_key,
                         files.key(item.source), exists)

    for prepared in _lookahead(prepare, found, threads, ahead):
        if isinstance(prepared, dict):
            yield prepared
            continue
        source = prepared.found.source
        if prepared.output_key is not None:
            if prepared.output_key == prepared.source_key:
                yield make_record(source, prepared.output, "failed",
                                  error="the output would replace the input")
                continue
            digest = hashlib.blake2b(prepared.output_key.encode(), digest_size=16).digest()
            if digest in claimed:
                yield make_record(
                    source, prepared.output, "failed",
                    error=f"the output name is already taken by {claimed[digest]}; "
                    "use a --name pattern that keeps outputs apart")
                continue
            claimed[digest] = source
            if prepared.exists:
                yield make_record(source, prepared.output, "skipped")
                continue
        yield Task(source=source, output=prepared.output, directory=prepared.directory,
                   pattern=pattern, fields=prepared.fields, format=prepared.fmt,
                   overwrite=overwrite)


def _input_format(files: LocalFiles, source: str) -> str:
    """The output format that keeps the input's: from its bytes, else its extension."""
    return (sniff_format(files.head(source, 16))
            or format_from_suffix(PurePosixPath(source).suffix) or "png")


def _lookahead(function: Callable[[Any], Any], items: Iterable[Any], threads: int,
               ahead: int) -> Iterator[Any]:
    """``map(function, items)`` in order, ``threads`` at a time, at most ``ahead`` ahead."""
    if threads <= 1:
        yield from map(function, items)
        return
    with ThreadPoolExecutor(threads, thread_name_prefix="retarget-plan") as executor:
        queue: deque = deque()
        for item in items:
            queue.append(executor.submit(function, item))
            if len(queue) >= ahead:
                yield queue.popleft().result()
        while queue:
            yield queue.popleft().result()

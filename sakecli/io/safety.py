"""Files sakecli may write, replace or remove: the markers that own them, temporaries, links refused, signals deferred.

Nothing is replaced unless it carries this package's marker at its fixed place (an artifact's HDF5 user block,
a page's first line, a PNG text chunk); temporaries are created with O_EXCL under random names and renamed
into place, so an interrupted write never leaves a half-written file under a final name."""

import contextlib
import errno
import io
import os
import re
import signal
import stat
import tempfile
import threading

import h5py

from ..errors import ArtifactError
from .schema import decode_attr

MAGIC = "sakecli-artifact-1"


#: part of the name of every temporary file this package writes (``.NAME.sakecli-tmp-RANDOM[.SUFFIX]``)
TEMP_TAG = ".sakecli-tmp-"


_TEMP_NAME = re.compile(r"^\..+\.sakecli-tmp-[A-Za-z0-9_]+(\.[A-Za-z0-9]+)?$")


#: the first bytes of every artifact (HDF5's user block, which HDF5 itself never writes): the marker by
#: which even a damaged artifact is known as sakecli's
HEAD_MARKER = (MAGIC + "\n").encode()


#: the user block's size (HDF5 puts its superblock after it)
USER_BLOCK = 512


#: the first line of every page `sake view` writes (:mod:`sakecli.cli.view`): the marker of a page it may replace
PAGE_HEAD = "<!DOCTYPE html>\n<!-- sakecli-artifact-1: a page written by sake view -->\n"


#: how far into a file its marker at the head is looked for (the PNG chunks before the image data)
MARKER_SCAN_BYTES = 1 << 20


#: the PNG text chunk (keyword, text) that marks a figure written by ``sake plot``
PNG_MARKER = ("sakecli", "sakecli-figure-1")


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _file_mode():
    """The mode a new file gets under the process's umask (tempfile's own files are 0600)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def open_temp(path, suffix=""):
    """A new temporary file that becomes ``path``: (descriptor open for writing, its name).

    Same folder, hidden, named ``.NAME.sakecli-tmp-RANDOM[SUFFIX]`` with an
    unpredictable part, and created exclusively (``O_CREAT | O_EXCL |
    O_NOFOLLOW``, Python's :func:`tempfile.mkstemp`): a file or a link already
    at that name is never opened, followed or replaced.
    """
    folder, base = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix=f".{base}{TEMP_TAG}", dir=folder)
    try:
        os.fchmod(fd, _file_mode())
    except OSError:
        os.close(fd)
        os.remove(tmp)
        raise
    return fd, tmp


def link_temp(source, path, suffix=""):
    """Hard-link the regular file ``source`` under a new temporary name for ``path``; returns that name.

    The name is unpredictable (tempfile's own random names, as :func:`open_temp`'s) and ``link`` never
    follows or replaces what is at it (EEXIST: another name is tried); ``source`` itself is linked, not a
    file a link there points to.
    """
    folder, base = os.path.split(os.path.abspath(path))
    names = tempfile._get_candidate_names()  # the generator mkstemp draws from
    for _ in range(tempfile.TMP_MAX):
        tmp = os.path.join(folder, f".{base}{TEMP_TAG}{next(names)}{suffix}")
        try:
            os.link(source, tmp, follow_symlinks=False)
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name", path)


def is_regular_file(path):
    """True for a regular file (not a folder, link, pipe, socket or device)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def read_head(path, size=MARKER_SCAN_BYTES):
    """The first ``size`` bytes of a regular file (never through a link, a pipe or a device), or None."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        chunks, left = [], size
        while left > 0:
            chunk = os.read(fd, left)
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError:
        return None
    finally:
        os.close(fd)


def _png_marked(head):
    """True when the PNG bytes ``head`` carry :data:`PNG_MARKER` in a text chunk before the image data."""
    wanted = PNG_MARKER[0].encode() + b"\x00" + PNG_MARKER[1].encode()
    at = len(_PNG_SIGNATURE)
    while at + 8 <= len(head):
        size, kind = int.from_bytes(head[at : at + 4], "big"), head[at + 4 : at + 8]
        if kind == b"tEXt" and head[at + 8 : at + 8 + size] == wanted:
            return True
        if kind in (b"IDAT", b"IEND"):
            return False
        at += 12 + size
    return False


def is_sakecli_png(path):
    """True when a regular file is a PNG whose text chunks hold :data:`PNG_MARKER` (``sake plot`` wrote it).

    The chunks before the image data are read (matplotlib writes its text
    chunks there), at most :data:`MARKER_SCAN_BYTES` bytes.
    """
    head = read_head(path)
    return head is not None and head.startswith(_PNG_SIGNATURE) and _png_marked(head)


def is_sakecli_file(path):
    """True when a regular file was written by sakecli, by its marker at the marker's fixed place.

    The first bytes of an artifact (:data:`HEAD_MARKER`, its HDF5 user block,
    there from the moment the file is created, so even a damaged one is
    known), the marker attribute of an artifact HDF5 can open (also one
    written before the user block), the first line of a page
    (:data:`PAGE_HEAD`), the text chunk of a figure (:data:`PNG_MARKER`).
    The marker text anywhere else in a file counts for nothing.
    """
    head = read_head(path)
    if head is None:
        return False
    if head.startswith((HEAD_MARKER, PAGE_HEAD.encode())):
        return True
    if head.startswith(_PNG_SIGNATURE):
        return _png_marked(head)
    try:
        with h5py.File(path, "r") as f:
            return MAGIC in (decode_attr(f.attrs.get("_magic")), decode_attr(f.attrs.get("_writer")))
    except Exception:  # h5py raises several types for files it cannot parse
        return False


def is_own_temp(folder, name):
    """True for a temporary file that sakecli made in ``folder`` (its name pattern and its marker)."""
    return bool(_TEMP_NAME.match(name)) and is_sakecli_file(os.path.join(folder, name))


def remove_own_temps(folder):
    """Remove the temporary files a killed sakecli run left in ``folder``; nothing else is touched."""
    for name in os.listdir(folder):
        if is_own_temp(folder, name):
            with contextlib.suppress(OSError):
                os.remove(os.path.join(folder, name))


def read_small_file(path, limit):
    """The bytes of a regular file of at most ``limit`` bytes, or None.

    Never opens a pipe, device, socket or folder (``O_NONBLOCK``, checked
    with ``fstat`` on the open descriptor), never follows a link, and reads
    at most ``limit + 1`` bytes whatever the file's size.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > limit:
            return None
        data = os.read(fd, limit + 1)
        return data if len(data) <= limit else None
    except OSError:
        return None
    finally:
        os.close(fd)


def same_file(a, b):
    """True when two paths name the same existing file."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_target(path, protected=None, owned=is_sakecli_file, foreign="is not a sakecli artifact"):
    """Refuse to write ``path`` unless it is absent or a regular file that ``owned`` says sakecli wrote.

    Parameters
    ----------
    path : str
    protected : dict path -> description, optional
        Files that must never be replaced (the inputs of the command); a folder
        (of images) is never written into.
    owned : callable path -> bool
        Which existing files may be replaced (default: :func:`is_sakecli_file`; ``sake plot`` passes
        :func:`is_sakecli_png`, so it replaces only its own figures).
    foreign : str
        What a file that ``owned`` refuses is, in the message.

    Raises
    ------
    ArtifactError
    """
    for other, what in (protected or {}).items():
        inside = bool(other) and os.path.isdir(other) and same_file(os.path.dirname(os.path.abspath(path)), other)
        if other and (same_file(path, other) or inside):
            where = what if not inside else f"in {what}"
            raise ArtifactError(f"'{path}' is {where}; sakecli never writes over its inputs: choose another output")
    if not os.path.lexists(path):
        return
    if not is_regular_file(path):
        raise ArtifactError(
            f"'{path}' exists and is not a regular file (a folder, link, pipe or device); "
            f"sakecli writes only regular files it owns: choose another output"
        )
    if not owned(path):
        raise ArtifactError(
            f"'{path}' exists and {foreign}; sakecli never overwrites a file it did not write: "
            f"move it away or choose another output"
        )


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM while HDF5 works; deliver them once it is done.

    An interrupt raised inside HDF5 (or inside the file callbacks it calls)
    can be swallowed or leave the library in a broken state, so it waits for
    the end of the operation and is then delivered as usual.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []

    def hold(signum, frame):
        caught.append(signum)

    old = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        if caught:
            signal.raise_signal(caught[0])


class GuardedFile(io.FileIO):
    """The file under an artifact being written: a failed write is recorded instead of raised into HDF5.

    HDF5 left with a failed write (a full disk) can crash the process when it
    later flushes or closes the file, so every write reports success to it and
    :class:`ArtifactWriter` checks :attr:`error` after each operation.
    """

    def __init__(self, fd, name):
        super().__init__(fd, "w+")
        self.name = name
        self.error = None

    def _write_bytes(self, data):
        """Write all of ``data`` (OSError on failure)."""
        view = memoryview(data).cast("B")
        while view.nbytes:
            done = super().write(view)
            view = view[done:]

    def write(self, data):
        size = memoryview(data).nbytes
        if self.error is None:
            try:
                self._write_bytes(data)
            except OSError as exc:
                self.error = exc
        return size

    def truncate(self, size=None):
        if self.error is None:
            try:
                return super().truncate(size)
            except OSError as exc:
                self.error = exc
        return size


#: (file, function) of the code HDF5 calls back into while it writes (also from a finalizer, at any
#: moment): a signal handler must not raise there (sakecli.cli.main retries the interrupt a moment later)
HDF5_CALLBACKS = frozenset(
    (f.__code__.co_filename, f.__code__.co_name)
    for f in (GuardedFile._write_bytes, GuardedFile.write, GuardedFile.truncate)
)

"""Reading files that come from students: regular files only, sizes bounded before reading.

A solution file or a rig log handed in by a student is hostile input on the
lab computer. :func:`read_bounded` is the one way this package reads such a
file: it opens the path without blocking (a FIFO cannot hang the reader),
refuses anything that is not a regular file (``/dev/zero``, FIFOs, sockets,
devices, directories; a symlink to a regular file is fine), checks the size
with ``fstat`` *before* reading, and reads at most the limit (a file that
grows while it is read is refused too). :func:`load_npz_bounded` adds the
checks an ``.npz`` archive needs: no pickles, only ``.npy`` members, a bound
on the uncompressed size (a zip bomb is refused before it is inflated), and a
truncated archive is a one-line error. :func:`find_non_finite` names the first
NaN or infinity anywhere in parsed JSON.

Errors are :class:`UntrustedFileError` (a ``ValueError``) with a one-line
message that names the file.

Examples
--------
>>> import os, tempfile
>>> from butterfly_edu.untrusted import read_bounded, UntrustedFileError
>>> path = os.path.join(tempfile.mkdtemp(), "plan.json")
>>> _ = open(path, "w").write('{"a": 1}')
>>> read_bounded(path, 100)
b'{"a": 1}'
>>> try:
...     read_bounded("/dev/zero", 100)
... except UntrustedFileError as error:
...     print(error)
/dev/zero: not a regular file (a character device); give the path of a file
>>> try:
...     read_bounded(path, 4, what="solution file")
... except UntrustedFileError as error:
...     print(str(error).split(": ", 1)[1])
solution file of 8 bytes is larger than the limit of 4 bytes
>>> find_non_finite({"orbit": {"mean_speed": float("nan")}})
'orbit.mean_speed'
"""
from __future__ import annotations

import math
import os
import stat
import zipfile

__all__ = ["UntrustedFileError", "open_bounded", "read_bounded", "load_npz_bounded", "find_non_finite", "MiB"]

MiB = 1 << 20


class UntrustedFileError(ValueError):
    """A file from a student that cannot be read safely; the message names the file."""


def _kind(mode):
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a plain file"


def open_bounded(path, max_bytes, what="file"):
    """A regular file of at most ``max_bytes`` bytes, opened for binary reading (checked before any byte is read).

    Opening never blocks (``O_NONBLOCK``: a FIFO is refused, not waited on);
    ``fstat`` on the open descriptor decides, so a symlink swapped after a
    check cannot smuggle in a device.

    Returns
    -------
    file object
        Binary, positioned at the start; the caller closes it.

    Raises
    ------
    UntrustedFileError
        Missing or unreadable, not a regular file, or larger than the limit.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        descriptor = os.open(path, flags)
    except OSError as error:
        raise UntrustedFileError(f"{path}: cannot read the {what} ({error.strerror})") from None
    try:
        info = os.fstat(descriptor)
        if not stat.S_ISREG(info.st_mode):
            raise UntrustedFileError(f"{path}: not a regular file ({_kind(info.st_mode)}); give the path of a file")
        if info.st_size > max_bytes:
            raise UntrustedFileError(f"{path}: {what} of {info.st_size} bytes is larger than the limit of "
                                     f"{max_bytes} bytes")
        return os.fdopen(descriptor, "rb")
    except BaseException:
        os.close(descriptor)
        raise


def read_bounded(path, max_bytes, what="file"):
    """The bytes of a regular file of at most ``max_bytes`` bytes (see :func:`open_bounded`).

    Parameters
    ----------
    path : str or path
    max_bytes : int
        Largest accepted size; checked on the open file before any byte is read.
    what : str
        What the file is, for the message ("solution file", "rig log").

    Returns
    -------
    bytes

    Raises
    ------
    UntrustedFileError
        Missing or unreadable, not a regular file, or too large (also when it grows while being read).
    """
    with open_bounded(path, max_bytes, what) as handle:
        try:
            data = handle.read(max_bytes + 1)
        except OSError as error:
            raise UntrustedFileError(f"{path}: cannot read the {what} ({error.strerror})") from None
    if len(data) > max_bytes:
        raise UntrustedFileError(f"{path}: {what} grew beyond the limit of {max_bytes} bytes while being read")
    return data


def load_npz_bounded(path, max_bytes, max_unpacked_bytes, what="run log"):
    """The arrays of an ``.npz`` archive as a dict, never unpickling and bounded in memory.

    Parameters
    ----------
    max_bytes : int
        Largest accepted archive.
    max_unpacked_bytes : int
        Largest accepted total of the members' uncompressed sizes.

    Raises
    ------
    UntrustedFileError
        For every unreadable, oversized, truncated or malformed archive, and for object arrays.
    """
    import numpy as np

    handle = open_bounded(path, max_bytes, what)
    try:
        with zipfile.ZipFile(handle) as archive:
            members = archive.infolist()
            unpacked = sum(member.file_size for member in members)
            if unpacked > max_unpacked_bytes:
                raise UntrustedFileError(f"{path}: {what} unpacks to {unpacked} bytes, more than the limit of "
                                         f"{max_unpacked_bytes} bytes")
            bad = [m.filename for m in members if not m.filename.endswith(".npy") or "/" in m.filename]
            if bad:
                raise UntrustedFileError(f"{path}: {what} holds {bad[0]!r}, which is not an array (.npy)")
        handle.seek(0)
        with np.load(handle, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    except UntrustedFileError:
        raise
    except zipfile.BadZipFile as error:
        raise UntrustedFileError(f"{path}: not a readable .npz archive ({error}); truncated or not a run log") from None
    except (ValueError, OSError, EOFError, KeyError, RuntimeError, NotImplementedError) as error:
        # numpy refuses object arrays (pickles) and malformed headers with ValueError; zlib errors are OSError/zlib.error
        raise UntrustedFileError(f"{path}: a member of the {what} cannot be read ({_one_line(error)})") from None
    except Exception as error:  # noqa: BLE001 - zlib.error and other decoder failures: still one line, naming the file
        raise UntrustedFileError(f"{path}: the {what} cannot be read ({type(error).__name__}: {_one_line(error)})") from None
    finally:
        handle.close()


def _one_line(error):
    return " ".join(str(error).split())[:200]


def find_non_finite(node, prefix=""):
    """Dotted path (``a.b[3]``) of the first NaN or infinite float in parsed JSON, or None.

    Iterative, so any depth the JSON parser accepted is walked without recursion.
    """
    if isinstance(node, float):
        return None if math.isfinite(node) else (prefix or "(top level)")
    stack = [(prefix, node)]
    while stack:
        where, value = stack.pop()
        items = value.items() if isinstance(value, dict) else enumerate(value)
        containers = []
        for key, item in items:
            # scalars are checked in place: no path is built for the millions of numbers of a big table
            if isinstance(item, float):
                if not math.isfinite(item):
                    return _child(where, key)
            elif isinstance(item, (dict, list)):
                containers.append((_child(where, key), item))
        stack.extend(reversed(containers))
    return None


def _child(where, key):
    if isinstance(key, int):
        return f"{where}[{key}]"
    return f"{where}.{key}" if where else str(key)

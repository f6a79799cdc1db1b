"""Input files read whole and bounded: the bytes or UTF-8 text of a regular file, and the size limits.

Anything else (a directory, a FIFO, a device, a file past the limit, text that is not UTF-8) is an
:class:`~psu_opt.exceptions.InputError` naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

from psu_opt.exceptions import InputError


#: The most bytes psu-opt reads of one input: a CSV of millions of readings is far below it, and
#: a file past it (or /dev/zero, a 2 GB line) would only fill memory. A YAML file (config, model,
#: errors, experiment) is a few KB; PyYAML reads about 1 MB in 5-10 s, so past MAX_YAML_BYTES it
#: would seem to hang.
MAX_INPUT_BYTES = 256 * 2**20
MAX_YAML_BYTES = 2 * 2**20


def _size_text(n_bytes: int) -> str:
    return f"{n_bytes / 2**20:g} MiB" if n_bytes >= 2**20 else f"{n_bytes} bytes"


def read_text(path: str | Path, limit: int = MAX_INPUT_BYTES) -> str:
    """The text of a file, UTF-8 (a byte-order mark is allowed); anything else is an InputError,
    as for :func:`read_bytes`."""
    p = Path(path)
    data = read_bytes(p, limit)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")  # universal newlines, as text mode reads


def read_bytes(path: str | Path, limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a file; anything else is an InputError: a directory, something that is not a
    regular file (a FIFO, which would wait for a writer, or a device such as /dev/zero, which never
    ends), or more than ``limit`` bytes (only that much is read)."""
    import stat

    p = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO does not wait for a writer; it is refused below.
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode) or not stat.S_ISREG(mode):
            os.close(fd)
            raise InputError(f"{p}: is a directory; give a file" if stat.S_ISDIR(mode) else
                             f"{p}: not a regular file (a FIFO, a device or a socket); psu-opt reads files: save the "
                             "data to a file and give that")
        with os.fdopen(fd, "rb") as fh:
            # In chunks: read(limit + 1) would allocate the whole limit (256 MB) for every small file.
            chunks, total = [], 0
            while total <= limit:
                chunk = fh.read(min(limit + 1 - total, 1 << 20))
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
            data = b"".join(chunks)
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    if len(data) > limit:
        raise InputError(f"{p}: larger than {_size_text(limit)}, more than any input psu-opt reads of this kind "
                         "(only that much was read)")
    return data

"""Whether a scheduler address answers with a Dask handshake, read with a deadline and a size
bound before ``dask.distributed`` (which trusts the length the peer sends) is let near it."""

from __future__ import annotations

import socket
import struct
import time

from candidefit.errors import InputError

__all__ = ["check_scheduler", "scheduler_error", "HANDSHAKE_MAX_BYTES"]

#: The largest handshake accepted (a scheduler's is about 60 bytes).
HANDSHAKE_MAX_BYTES = 1 << 16
_HANDSHAKE_KEYS = ("compression", "python", "pickle-protocol")


class _NotDask(Exception):
    """The peer answered, but not with a Dask handshake."""


def scheduler_error(address: str, why: str, exc: BaseException | None = None) -> InputError:
    """``scheduler ADDRESS: WHY[: EXC]`` as an InputError of the parameter ``scheduler``."""
    if exc is not None:
        why = f"{why}: {' '.join(str(exc).split()) or type(exc).__name__}"
    return InputError(f"scheduler {address}: {why}", param="scheduler")


def _recv(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Exactly ``n`` bytes from ``sock`` before ``deadline`` (socket.timeout after it)."""
    data = bytearray()
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(min(n - len(data), 65536))
        if not chunk:
            raise _NotDask(f"closed the connection after {len(data)} byte(s)")
        data += chunk
    return bytes(data)


def _handshake(body: bytes) -> dict:
    """The handshake message of ``body`` (the frames after the length); _NotDask if it is none."""
    from distributed.protocol.core import loads
    from distributed.protocol.utils import unpack_frames

    (n_frames,) = struct.unpack_from("Q", body)
    if not 1 <= n_frames < len(body) // 8:  # their lengths must fit in the body: nothing large is made
        raise _NotDask("sent something that is not a Dask handshake")
    try:
        frames, missing = unpack_frames(body, partial=True)
        message = loads(frames, deserialize=False) if not missing else None
    except Exception:  # noqa: BLE001 - any decoding failure: not Dask's protocol
        message = None
    if not isinstance(message, dict) or not all(k in message for k in _HANDSHAKE_KEYS):
        raise _NotDask("sent something that is not a Dask handshake")
    return message


def check_scheduler(address: str, timeout: float) -> None:
    """Refuse (InputError, ``param='scheduler'``) a ``tcp://`` address where no Dask server sends its
    handshake within ``timeout`` seconds; other schemes are left to ``distributed``."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location)
    except (ValueError, TypeError):
        return  # distributed's own error, one line (runner._cluster)
    if scheme != "tcp":
        return
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise scheduler_error(address, "cannot reach it", exc) from None
    try:
        (n,) = struct.unpack("Q", _recv(sock, 8, deadline))
        if not 16 <= n <= HANDSHAKE_MAX_BYTES:
            raise _NotDask(f"sent something that is not a Dask handshake (a first frame of {n} bytes)")
        _handshake(_recv(sock, n, deadline))
    except TimeoutError:
        why = f"sent no Dask handshake within {timeout:g} s (not Dask, or not answering)"
        raise scheduler_error(address, why) from None
    except _NotDask as exc:
        raise scheduler_error(address, f"not Dask: it {exc}") from None
    except OSError as exc:
        raise scheduler_error(address, "not Dask: reading its answer failed", exc) from None
    finally:
        sock.close()

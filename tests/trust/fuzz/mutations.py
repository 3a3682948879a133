"""Byte-level mutations of valid inputs, and the hypothesis strategy that draws them.

An operation is ``(kind, position, argument)``; positions wrap modulo the current length, so any
drawn integer is valid. Kinds: ``flip`` (argument: bit 0–7), ``set`` (byte 0–255), ``insert``,
``replace`` and ``extend`` (bytes), ``delete`` (argument: bytes, deletes that many),
``truncate`` (cut from the position on), ``swap_lines`` and ``duplicate_line`` (on ``\\n``).
"""

from __future__ import annotations

from hypothesis import strategies as st

KINDS = ("flip", "set", "insert", "replace", "delete", "truncate", "extend", "swap_lines",
         "duplicate_line")
_TOKENS = [b"=", b"[", b"]", b"\n", b'"', b"-", b",", b"0", b"e9", b"nan", b"\x80", b"\x00"]


def mutate(data: bytes, ops) -> bytes:
    """``data`` with the operations ``ops`` applied in order."""
    b = bytearray(data)
    for kind, pos, arg in ops:
        i = pos % (len(b) + 1)
        if kind == "flip" and b:
            b[i % len(b)] ^= 1 << (arg[0] % 8)
        elif kind == "set" and b:
            b[i % len(b)] = arg[0]
        elif kind == "insert":
            b[i:i] = arg
        elif kind == "replace":
            b[i:i + len(arg)] = arg
        elif kind == "delete":
            del b[i:i + len(arg)]
        elif kind == "truncate":
            del b[i:]
        elif kind == "extend":
            b += arg
        elif kind in ("swap_lines", "duplicate_line"):
            lines = bytes(b).split(b"\n")
            k = pos % len(lines)
            if kind == "swap_lines":
                j = (k + 1) % len(lines)
                lines[k], lines[j] = lines[j], lines[k]
            else:
                lines.insert(k, lines[k])
            b = bytearray(b"\n".join(lines))
    return bytes(b)


def operations(kinds=KINDS, max_ops: int = 5, max_bytes: int = 8):
    """Lists of 1–``max_ops`` operations of the given kinds; arguments are random bytes or
    tokens that matter to text formats (TOML/CSV syntax, a non-UTF-8 byte, NUL)."""
    arg = st.one_of(st.binary(min_size=1, max_size=max_bytes), st.sampled_from(_TOKENS))
    op = st.tuples(st.sampled_from(list(kinds)), st.integers(0, 10**6), arg)
    return st.lists(op, min_size=1, max_size=max_ops)

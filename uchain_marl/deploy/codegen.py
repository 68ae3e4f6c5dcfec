"""Text and numbers that reach generated code, made safe for their target, in one place.

``uchain export`` writes values that come from data (a policy's name, a radio
preset's name, a network's weights, a schedule's settings) into C sources and
headers, the Crazyflie app, Markdown READMEs, JSON manifests and ONNX metadata.
A name holding ``*/``, a newline and a function would otherwise close a C comment
and add code to the build. Every emitter writes data only through these functions:

- :func:`plain_text`: free text (a name) for a C comment, a Markdown file or ONNX
  metadata. The characters of :data:`PLAIN_CHARACTERS` stay as they are; every other
  character is written as the ``%XX`` escapes of its UTF-8 bytes, ``%`` itself
  included (the form ``urllib.parse.unquote`` reverses). The result holds no ``*``
  (no comment can end or open), no backslash or ``?`` (no line splice, no ``??/``
  trigraph), no ``#`` or newline (no preprocessor line, no Markdown heading), no
  quote, backtick, ``<`` or ``&`` and no control character.
- :func:`c_string`: a C string literal holding the text's exact UTF-8 bytes: plain
  characters as they are, every other byte as a three-digit octal escape (an octal
  escape ends after three digits, unlike ``\\x``, so it never swallows the next
  character; no ``?`` is left to form a trigraph).
- :func:`c_identifier`: a name that must already be a C identifier, checked.
- :func:`c_float`, :func:`c_int`: a literal of a finite float32 (printed with the
  shortest digits that read back as the same float32) or of an integer; NaN,
  infinity, a value float32 cannot hold, a bool or a string is refused.
- :func:`json_text`: strict JSON (NaN and infinity refused).

A value that cannot be made safe raises :class:`CodegenError` naming its field.
"""

from __future__ import annotations

import json
import math
import string
from numbers import Integral, Real

import numpy as np

from ..errors import UChainError

__all__ = ["CodegenError", "MAX_TEXT_CHARS", "PLAIN_CHARACTERS", "c_float", "c_identifier", "c_int",
           "c_string", "json_text", "plain_text"]

#: the characters free text keeps as they are in every target
PLAIN_CHARACTERS = frozenset(string.ascii_letters + string.digits + " '()+,-./:;=^_")
#: the longest free text (a name) an export writes, characters
MAX_TEXT_CHARS = 200
#: the escape character of :func:`plain_text`
_PERCENT = "%"
#: a C identifier (a macro or variable name built from a field's name)
_IDENTIFIER_START = frozenset(string.ascii_letters + "_")
_IDENTIFIER_REST = _IDENTIFIER_START | frozenset(string.digits)


class CodegenError(UChainError):
    """A value that cannot be written into generated code."""


def _checked_text(value: object, field: str) -> bytes:
    """``value``'s UTF-8 bytes, once it is a string of at most MAX_TEXT_CHARS characters."""
    if not isinstance(value, str):
        raise CodegenError(f"{field}: expected a string, got {type(value).__name__}")
    if len(value) > MAX_TEXT_CHARS:
        raise CodegenError(f"{field}: {len(value)} characters, at most {MAX_TEXT_CHARS}")
    try:
        return value.encode("utf-8")
    except UnicodeEncodeError:
        raise CodegenError(f"{field}: not valid Unicode (a lone surrogate)") from None


def plain_text(value: object, field: str) -> str:
    """``value`` in the comment-, Markdown- and metadata-safe form (see the module)."""
    _checked_text(value, field)
    return "".join(ch if ch in PLAIN_CHARACTERS else
                   "".join(f"{_PERCENT}{byte:02X}" for byte in ch.encode("utf-8"))
                   for ch in value)


def c_string(value: object, field: str) -> str:
    """``value`` as a C string literal of its exact UTF-8 bytes, quotes included."""
    data = _checked_text(value, field)
    body = "".join(chr(byte) if chr(byte) in PLAIN_CHARACTERS else f"\\{byte:03o}" for byte in data)
    return f'"{body}"'


def c_identifier(value: object, field: str) -> str:
    """``value`` if it is a C identifier (letters, digits, ``_``; not starting with a digit)."""
    text = _checked_text(value, field).decode("utf-8")
    if not text or text[0] not in _IDENTIFIER_START or not set(text) <= _IDENTIFIER_REST:
        raise CodegenError(f"{field}: {text!r} is not a C identifier")
    return text


def _real(value: object, field: str) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, Real):
        raise CodegenError(f"{field}: expected a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise CodegenError(f"{field}: {number} is not a finite number")
    return number


def c_float(value: object, field: str = "a number of the generated code") -> str:
    """A float32 C literal that reads back as the same float32 (finite values only)."""
    number = _real(value, field)
    with np.errstate(over="ignore"):
        single = np.float32(number)
    if not np.isfinite(single):
        raise CodegenError(f"{field}: {number} is outside the float32 range")
    text = str(single)  # numpy prints the shortest digits that read back the same float32
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


def c_int(value: object, field: str, low: int, high: int) -> str:
    """A C integer literal of ``value`` in [low, high] (an int, never a bool or a float)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, Integral):
        raise CodegenError(f"{field}: expected an integer, got {type(value).__name__}")
    number = int(value)
    if not low <= number <= high:
        raise CodegenError(f"{field}: {number} is outside [{low}, {high}]")
    return str(number)


def json_text(value: object, field: str) -> str:
    """``value`` as indented strict JSON with a final newline (NaN and infinity refused)."""
    try:
        return json.dumps(value, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise CodegenError(f"{field}: not writable as strict JSON ({exc})") from None

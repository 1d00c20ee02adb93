"""Secrets never leave the process: one helper renders URLs, mappings and text without them.

Used wherever a value may carry a credential on its way to a row, a log line, the status file,
a report, stdout or an error message:

* :func:`redact_url` -- ``postgresql+psycopg://user:PASSWORD@host/db`` becomes
  ``postgresql+psycopg://user:***@host/db``; query parameters named like a secret
  (``?password=...``, ``sslpassword``, ``token`` ...) are masked too.
* :func:`redact_text` -- every URL with a password inside a free text (an exception message).
* :func:`redact_mapping` -- a configuration snapshot: values under secret-looking keys
  (``password``, ``passwd``, ``secret``, ``token``, ``key``, ``credential``, ``auth``) become
  ``"***"``, and every string is passed through :func:`redact_text`.

Pure string work (no SQLAlchemy), so the kernel and every layer can use it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any
from urllib.parse import parse_qsl, urlencode

MASK = "***"
#: a key whose value is a secret (matched case-insensitively as a word part: ``db_password``, ``apiKey``)
SECRET_KEY = re.compile(
    r"(pass(word|wd)?|secret|token|api[_-]?key|private[_-]?key|^key$|_key$|credential|auth)", re.IGNORECASE
)
# scheme://[user[:password]@]rest -- the password is what lies between the first ':' after
# '//' and the last '@' before the host part
_URL = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]*://)(?P<rest>[^\s'\"<>]+)")


def is_secret_key(key: str) -> bool:
    """Whether a mapping key names a secret (``password``, ``token``, ``api_key``, ...)."""
    return bool(SECRET_KEY.search(str(key)))


def redact_url(url: str) -> str:
    """``url`` with its password (and secret query parameters) replaced by ``***``; other text as is."""
    s = str(url)
    m = _URL.fullmatch(s)
    if m is None:
        return s
    return _redact_match(m)


def _redact_match(m: re.Match) -> str:
    scheme, rest = m.group("scheme"), m.group("rest")
    q = min((i for i in (rest.find("?"), rest.find("#")) if i != -1), default=len(rest))
    at = rest.rfind("@", 0, q)  # the last '@' before the query: an unquoted password may hold '/' or '@'
    if at != -1:
        userinfo = rest[:at]
        if ":" in userinfo and not userinfo.startswith("/"):
            rest = f"{userinfo.split(':', 1)[0]}:{MASK}{rest[at:]}"
    q = rest.find("?")
    if q != -1:
        head, query = rest[:q], rest[q + 1 :]
        query, hash_, frag = query.partition("#")
        pairs = parse_qsl(query, keep_blank_values=True)
        if any(is_secret_key(k) for k, _ in pairs):
            query = urlencode([(k, MASK if is_secret_key(k) else v) for k, v in pairs], safe="*")
        rest = f"{head}?{query}{hash_}{frag}"
    return f"{scheme}{rest}"


def redact_text(text: str) -> str:
    """Every URL inside ``text`` rendered without its password."""
    s = str(text)
    if "://" not in s:
        return s
    return _URL.sub(_redact_in_text, s)


def _redact_in_text(m: re.Match) -> str:
    """A URL inside prose: trailing punctuation (``:``, ``,``, ``.``, ``)`` ...) is not part of it."""
    whole = m.group(0)
    core = whole.rstrip(".,;:)]}!")
    inner = _URL.fullmatch(core)
    return (_redact_match(inner) if inner else core) + whole[len(core) :]


def redact_mapping(obj: Any) -> Any:
    """A copy of ``obj`` (mappings, lists, strings) with secrets masked (see the module docstring)."""
    if isinstance(obj, Mapping):
        return {k: MASK if is_secret_key(k) and v is not None else redact_mapping(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(redact_mapping(v) for v in obj)
    if isinstance(obj, list):
        return [redact_mapping(v) for v in obj]
    if isinstance(obj, str):
        return redact_text(obj)
    return obj

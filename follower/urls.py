"""Robot URLs: validation and redaction (ground floor: the profile model and the NAOqi backend use it).

A URL may carry ``user:password@`` (accepted for ``tcps://``); it must never be shown or stored,
so every URL that reaches a message, a profile dump or a recording goes through :func:`redact_url`.
"""

from __future__ import annotations

import re
from urllib.parse import urlsplit

ROBOT_SCHEMES = ("tcp", "tcps")
ALLOWED = "tcp://HOST:PORT or tcps://HOST:PORT (port 1-65535, e.g. tcp://192.168.1.10:9559)"
_USERINFO = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*://)[^/\s]*@")  # up to the authority's last @


def redact_url(url: str) -> str:
    """The URL without any ``user:password@`` part. Never raises, whatever the text."""
    return _USERINFO.sub(lambda m: m.group("scheme"), str(url))


def check_robot_url(url: str) -> str:
    """``url`` if it is a usable robot URL, else ValueError saying what is allowed (the URL
    itself is not in the message: the caller shows it, redacted)."""
    try:
        parts = urlsplit(url)
        host = parts.hostname
    except ValueError as e:  # e.g. an unclosed IPv6 bracket
        raise ValueError(f"not a URL ({e}); expected {ALLOWED}") from None
    if parts.scheme not in ROBOT_SCHEMES:
        raise ValueError(f"scheme '{parts.scheme}' is not tcp or tcps; expected {ALLOWED}")
    if not host:
        raise ValueError(f"no host; expected {ALLOWED}")
    try:
        port = parts.port
    except ValueError:
        port = -1
    if port is None or not 1 <= port <= 65535:
        raise ValueError(f"the port must be 1-65535; expected {ALLOWED}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"no path or query allowed; expected {ALLOWED}")
    return url
